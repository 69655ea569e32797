//! Reader and writer for PCD v0.7 point clouds (`DATA ascii`, `binary`, `binary_compressed`).
//!
//! Written here rather than taken from a crate so that every size in the header is checked
//! against the body and the point limit before anything is allocated, and so that each
//! failure names its cause. Any field set that contains `x y z` (as `F` 4 or 8 bytes) is
//! accepted; other fields (`rgb`, `rgba`, `label`, `normal_*`, ...) are skipped.

use crate::perception::cloud::PointCloud;
use crate::perception::error::CloudError;
use crate::perception::io::lzf;

#[derive(Debug, Clone, Copy, PartialEq)]
enum DataKind {
    Ascii,
    Binary,
    BinaryCompressed,
}

#[derive(Debug, Clone)]
struct Field {
    name: String,
    size: usize,
    kind: u8,
    count: usize,
}

struct Header {
    fields: Vec<Field>,
    width: usize,
    height: usize,
    points: usize,
    data: DataKind,
    body_offset: usize,
}

fn header_err(msg: impl Into<String>) -> CloudError {
    CloudError::PcdHeader(msg.into())
}

fn parse_usize(key: &str, v: &str) -> Result<usize, CloudError> {
    v.parse::<usize>()
        .map_err(|_| header_err(format!("{key} value {v:?} is not a non-negative integer")))
}

fn parse_header(bytes: &[u8]) -> Result<Header, CloudError> {
    let mut pos = 0usize;
    let mut names: Option<Vec<String>> = None;
    let mut sizes: Option<Vec<usize>> = None;
    let mut types: Option<Vec<u8>> = None;
    let mut counts: Option<Vec<usize>> = None;
    let (mut width, mut height, mut points) = (None, None, None);
    loop {
        if pos >= bytes.len() {
            return Err(header_err("ended before the DATA line"));
        }
        let end = bytes[pos..]
            .iter()
            .position(|&b| b == b'\n')
            .map(|e| pos + e)
            .unwrap_or(bytes.len());
        if end - pos > 4096 {
            return Err(header_err("header line longer than 4096 bytes"));
        }
        let line = std::str::from_utf8(&bytes[pos..end])
            .map_err(|_| header_err("header is not text"))?
            .trim();
        pos = (end + 1).min(bytes.len().max(end + 1));
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut it = line.split_whitespace();
        let key = it.next().unwrap_or_default().to_ascii_uppercase();
        let vals: Vec<&str> = it.collect();
        if vals.len() > 1024 {
            return Err(header_err(format!("{key} has more than 1024 entries")));
        }
        match key.as_str() {
            "VERSION" | "VIEWPOINT" => {}
            "FIELDS" | "COLUMNS" => names = Some(vals.iter().map(|s| s.to_string()).collect()),
            "SIZE" => {
                sizes = Some(
                    vals.iter()
                        .map(|v| parse_usize("SIZE", v))
                        .collect::<Result<_, _>>()?,
                )
            }
            "TYPE" => {
                types = Some(
                    vals.iter()
                        .map(|v| match *v {
                            "F" | "U" | "I" => Ok(v.as_bytes()[0]),
                            other => Err(header_err(format!("TYPE {other:?} is not F, U or I"))),
                        })
                        .collect::<Result<_, _>>()?,
                )
            }
            "COUNT" => {
                counts = Some(
                    vals.iter()
                        .map(|v| parse_usize("COUNT", v))
                        .collect::<Result<_, _>>()?,
                )
            }
            "WIDTH" => width = Some(parse_usize("WIDTH", vals.first().unwrap_or(&""))?),
            "HEIGHT" => height = Some(parse_usize("HEIGHT", vals.first().unwrap_or(&""))?),
            "POINTS" => points = Some(parse_usize("POINTS", vals.first().unwrap_or(&""))?),
            "DATA" => {
                let kind = match vals.first().copied().unwrap_or("") {
                    "ascii" => DataKind::Ascii,
                    "binary" => DataKind::Binary,
                    "binary_compressed" => DataKind::BinaryCompressed,
                    other => return Err(CloudError::PcdUnknownData(other.to_string())),
                };
                let names = names.ok_or_else(|| header_err("no FIELDS line"))?;
                let n = names.len();
                let sizes = sizes.ok_or_else(|| header_err("no SIZE line"))?;
                let types = types.ok_or_else(|| header_err("no TYPE line"))?;
                let counts = counts.unwrap_or_else(|| vec![1; n]);
                if sizes.len() != n || types.len() != n || counts.len() != n {
                    return Err(header_err(format!(
                        "FIELDS has {n} entries but SIZE has {}, TYPE {}, COUNT {}",
                        sizes.len(),
                        types.len(),
                        counts.len()
                    )));
                }
                let mut fields = Vec::with_capacity(n);
                for i in 0..n {
                    if ![1, 2, 4, 8].contains(&sizes[i]) {
                        return Err(header_err(format!(
                            "field {} has SIZE {}, expected 1, 2, 4 or 8",
                            names[i], sizes[i]
                        )));
                    }
                    if counts[i] == 0 || counts[i] > 4096 {
                        return Err(header_err(format!(
                            "field {} has COUNT {}",
                            names[i], counts[i]
                        )));
                    }
                    fields.push(Field {
                        name: names[i].clone(),
                        size: sizes[i],
                        kind: types[i],
                        count: counts[i],
                    });
                }
                let width = width.ok_or_else(|| header_err("no WIDTH line"))?;
                let height = height.unwrap_or(1);
                let points = points.unwrap_or(width.saturating_mul(height));
                if width.checked_mul(height) != Some(points) {
                    return Err(header_err(format!(
                        "WIDTH {width} x HEIGHT {height} does not equal POINTS {points}"
                    )));
                }
                return Ok(Header {
                    fields,
                    width,
                    height,
                    points,
                    data: kind,
                    body_offset: pos,
                });
            }
            _ => {}
        }
    }
}

/// Where x, y, z sit inside one point record, and their byte widths.
fn xyz_layout(fields: &[Field]) -> Result<[(usize, usize, usize); 3], CloudError> {
    let mut out = [(usize::MAX, 0usize, 0usize); 3];
    let mut offset = 0usize;
    for (fi, f) in fields.iter().enumerate() {
        let slot = match f.name.as_str() {
            "x" => Some(0),
            "y" => Some(1),
            "z" => Some(2),
            _ => None,
        };
        if let Some(s) = slot {
            if f.kind != b'F' || !(f.size == 4 || f.size == 8) || f.count != 1 {
                return Err(header_err(format!(
                    "field {} must be TYPE F, SIZE 4 or 8, COUNT 1",
                    f.name
                )));
            }
            out[s] = (fi, offset, f.size);
        }
        offset += f.size * f.count;
    }
    for (s, name) in ["x", "y", "z"].iter().enumerate() {
        if out[s].0 == usize::MAX {
            return Err(CloudError::MissingField(name));
        }
    }
    Ok(out)
}

fn read_float(bytes: &[u8], size: usize) -> f32 {
    if size == 4 {
        f32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]])
    } else {
        let mut b = [0u8; 8];
        b.copy_from_slice(&bytes[..8]);
        f64::from_le_bytes(b) as f32
    }
}

/// Bytes of decompressed `binary_compressed` data a parse may hold per point it is allowed
/// ([`parse_pcd`]'s budget: `max_points` times this): x y z (12) plus up to 52 bytes of fields
/// laid out before them (rgb, normals, curvature, labels).
pub const DECODED_BYTES_PER_POINT: usize = 64;

/// Parses a PCD file held in memory, with a decompression budget of
/// [`DECODED_BYTES_PER_POINT`] per allowed point.
///
/// # Errors
/// As [`parse_pcd_limited`].
pub fn parse_pcd(bytes: &[u8], max_points: usize) -> Result<PointCloud, CloudError> {
    parse_pcd_limited(
        bytes,
        max_points,
        max_points.saturating_mul(DECODED_BYTES_PER_POINT),
    )
}

/// Parses a PCD file held in memory. A `binary_compressed` body is decompressed only as far as
/// its last x/y/z block, and only when that prefix fits `max_decoded_bytes`: a small file that
/// declares gigabytes (a compression bomb) is refused before anything is allocated.
///
/// # Errors
/// [`CloudError`] for a malformed header, an unknown `DATA` kind, missing x/y/z, a truncated
/// body, a point count over `max_points`, a decoded size over `max_decoded_bytes`, or corrupt
/// compressed data.
pub fn parse_pcd_limited(
    bytes: &[u8],
    max_points: usize,
    max_decoded_bytes: usize,
) -> Result<PointCloud, CloudError> {
    let h = parse_header(bytes)?;
    if h.points > max_points {
        return Err(CloudError::TooManyPoints {
            points: h.points,
            limit: max_points,
        });
    }
    let layout = xyz_layout(&h.fields)?;
    let record = h
        .fields
        .iter()
        .try_fold(0usize, |acc, f| {
            f.size.checked_mul(f.count).and_then(|b| acc.checked_add(b))
        })
        .ok_or_else(|| header_err("the fields' SIZE x COUNT overflows"))?;
    let overflow = || header_err(format!("{} points of {record} bytes overflow", h.points));
    let body = &bytes[h.body_offset.min(bytes.len())..];
    let n = h.points;
    let points = match h.data {
        DataKind::Binary => {
            let needed = n.checked_mul(record).ok_or_else(overflow)?;
            if body.len() < needed {
                return Err(CloudError::Truncated {
                    needed,
                    available: body.len(),
                });
            }
            let mut pts = Vec::with_capacity(n);
            for i in 0..n {
                let r = &body[i * record..(i + 1) * record];
                pts.push(layout.map(|(_, off, size)| read_float(&r[off..], size)));
            }
            pts
        }
        DataKind::BinaryCompressed => {
            if body.len() < 8 {
                return Err(CloudError::Truncated {
                    needed: 8,
                    available: body.len(),
                });
            }
            let csize = u32::from_le_bytes([body[0], body[1], body[2], body[3]]) as usize;
            let usize_ = u32::from_le_bytes([body[4], body[5], body[6], body[7]]) as usize;
            let needed = n.checked_mul(record).ok_or_else(overflow)?;
            if usize_ != needed {
                return Err(CloudError::PcdHeader(format!(
                    "compressed block declares {usize_} uncompressed bytes, {n} points need {needed}"
                )));
            }
            if body.len() - 8 < csize {
                return Err(CloudError::Truncated {
                    needed: csize + 8,
                    available: body.len(),
                });
            }
            // LZF expands at most about 88x (a 2-byte reference yields up to 264 bytes).
            if needed > csize.saturating_mul(132) + 64 {
                return Err(CloudError::Lzf(format!(
                    "{csize} compressed bytes cannot hold {needed} bytes"
                )));
            }
            // Field after field: each field's block holds all points' values.
            let mut block_start = Vec::with_capacity(h.fields.len());
            let mut acc = 0usize;
            for f in &h.fields {
                block_start.push(acc);
                acc += f.size * f.count * n; // at most `needed`, checked above
            }
            let keep = layout
                .iter()
                .map(|&(fi, _, size)| block_start[fi] + size * n)
                .max()
                .unwrap_or(0);
            if keep > max_decoded_bytes {
                return Err(CloudError::DecodeBudget {
                    needed: keep,
                    budget: max_decoded_bytes,
                });
            }
            let raw = lzf::decompress_prefix(&body[8..8 + csize], needed, keep)?;
            let mut pts = Vec::with_capacity(n);
            for i in 0..n {
                pts.push(layout.map(|(fi, _, size)| {
                    let o = block_start[fi] + i * size;
                    read_float(&raw[o..], size)
                }));
            }
            pts
        }
        DataKind::Ascii => ascii_points(body, &h, &layout)?,
    };
    Ok(PointCloud {
        points,
        width: h.width,
        height: h.height,
        intrinsics: None,
    })
}

/// An ascii body's x/y/z, one point a line.
fn ascii_points(
    body: &[u8],
    h: &Header,
    layout: &[(usize, usize, usize); 3],
) -> Result<Vec<[f32; 3]>, CloudError> {
    let n = h.points;
    let text = std::str::from_utf8(body)
        .map_err(|_| CloudError::BadValue("ascii body is not text".into()))?;
    let mut col = Vec::with_capacity(h.fields.len());
    let mut acc = 0usize;
    for f in &h.fields {
        col.push(acc);
        acc += f.count;
    }
    let values_per_point = acc;
    let xyz_cols = layout.map(|(fi, _, _)| col[fi]);
    let mut pts = Vec::new();
    for (line_no, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        if pts.len() == n {
            return Err(CloudError::CountMismatch {
                claimed: n,
                found: n + 1,
            });
        }
        let vals: Vec<&str> = line.split_whitespace().collect();
        if vals.len() != values_per_point {
            return Err(CloudError::BadValue(format!(
                "ascii line {} has {} values, fields need {values_per_point}",
                line_no + 1,
                vals.len()
            )));
        }
        let mut p = [0f32; 3];
        for (s, &c) in xyz_cols.iter().enumerate() {
            p[s] = parse_ascii_float(vals[c]).ok_or_else(|| {
                CloudError::BadValue(format!(
                    "ascii line {}: {:?} is not a number",
                    line_no + 1,
                    vals[c]
                ))
            })?;
        }
        pts.push(p);
    }
    if pts.len() != n {
        return Err(CloudError::CountMismatch {
            claimed: n,
            found: pts.len(),
        });
    }
    Ok(pts)
}

fn parse_ascii_float(s: &str) -> Option<f32> {
    match s {
        "nan" | "NaN" | "-nan" | "NAN" => Some(f32::NAN),
        _ => s.parse::<f32>().ok(),
    }
}

/// How to encode the body when writing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PcdEncoding {
    Ascii,
    Binary,
    BinaryCompressed,
}

/// Writes an `x y z` PCD v0.7 file.
pub fn write_pcd(cloud: &PointCloud, encoding: PcdEncoding) -> Vec<u8> {
    let n = cloud.points.len();
    let data = match encoding {
        PcdEncoding::Ascii => "ascii",
        PcdEncoding::Binary => "binary",
        PcdEncoding::BinaryCompressed => "binary_compressed",
    };
    let mut out = format!(
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {}\nHEIGHT {}\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n",
        cloud.width, cloud.height
    )
    .into_bytes();
    match encoding {
        PcdEncoding::Ascii => {
            for p in &cloud.points {
                out.extend_from_slice(format!("{} {} {}\n", p[0], p[1], p[2]).as_bytes());
            }
        }
        PcdEncoding::Binary => {
            for p in &cloud.points {
                for v in p {
                    out.extend_from_slice(&v.to_le_bytes());
                }
            }
        }
        PcdEncoding::BinaryCompressed => {
            let mut raw = Vec::with_capacity(n * 12);
            for axis in 0..3 {
                for p in &cloud.points {
                    raw.extend_from_slice(&p[axis].to_le_bytes());
                }
            }
            let comp = lzf::compress(&raw);
            out.extend_from_slice(&(comp.len() as u32).to_le_bytes());
            out.extend_from_slice(&(raw.len() as u32).to_le_bytes());
            out.extend_from_slice(&comp);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> PointCloud {
        PointCloud {
            points: vec![
                [0.0, 0.1, 1.0],
                [f32::NAN, f32::NAN, f32::NAN],
                [-0.5, 0.25, 2.0],
                [1.5, -1.0, 0.75],
            ],
            width: 2,
            height: 2,
            intrinsics: None,
        }
    }

    fn same(a: &PointCloud, b: &PointCloud) -> bool {
        a.width == b.width
            && a.height == b.height
            && a.points.iter().zip(&b.points).all(|(p, q)| {
                p.iter()
                    .zip(q)
                    .all(|(x, y)| (x.is_nan() && y.is_nan()) || x == y)
            })
    }

    #[test]
    fn all_three_encodings_roundtrip() {
        for enc in [
            PcdEncoding::Ascii,
            PcdEncoding::Binary,
            PcdEncoding::BinaryCompressed,
        ] {
            let bytes = write_pcd(&sample(), enc);
            let back = parse_pcd(&bytes, 100).unwrap();
            assert!(same(&sample(), &back), "{enc:?}");
        }
    }

    #[test]
    fn extra_fields_are_skipped() {
        let text = "VERSION 0.7\nFIELDS label x y z rgba\nSIZE 4 4 4 4 4\nTYPE U F F F U\nCOUNT 1 1 1 1 1\nWIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA ascii\n7 1 2 3 99\n8 4 5 6 100\n";
        let c = parse_pcd(text.as_bytes(), 10).unwrap();
        assert_eq!(c.points, vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]);
    }

    #[test]
    fn bad_files_name_their_problem() {
        let good = write_pcd(&sample(), PcdEncoding::Binary);
        // Truncated body.
        let cut = &good[..good.len() - 5];
        assert!(matches!(
            parse_pcd(cut, 100),
            Err(CloudError::Truncated { .. })
        ));
        // Header claims far more points than the body holds: no allocation, an error.
        let text = String::from_utf8_lossy(&good).replace("POINTS 4", "POINTS 4000000000");
        let text = text.replace("WIDTH 2", "WIDTH 2000000000");
        assert!(parse_pcd(text.as_bytes(), usize::MAX).is_err());
        // Over the point limit.
        assert!(matches!(
            parse_pcd(&good, 3),
            Err(CloudError::TooManyPoints { limit: 3, .. })
        ));
        // Unknown DATA kind.
        let t = String::from_utf8_lossy(&good).replace("DATA binary", "DATA weird");
        assert_eq!(
            parse_pcd(t.as_bytes(), 100),
            Err(CloudError::PcdUnknownData("weird".into()))
        );
        // No z field.
        let t = "FIELDS x y\nSIZE 4 4\nTYPE F F\nCOUNT 1 1\nWIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA ascii\n1 2\n";
        assert_eq!(
            parse_pcd(t.as_bytes(), 100),
            Err(CloudError::MissingField("z"))
        );
        // Ascii with fewer points than claimed.
        let t = "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 3\nPOINTS 3\nDATA ascii\n1 2 3\n";
        assert_eq!(
            parse_pcd(t.as_bytes(), 100),
            Err(CloudError::CountMismatch {
                claimed: 3,
                found: 1
            })
        );
        // Compressed block whose sizes disagree with the header.
        let mut comp = write_pcd(&sample(), PcdEncoding::BinaryCompressed);
        let at = comp.len()
            - (comp.len()
                - String::from_utf8_lossy(&comp)
                    .find("DATA binary_compressed\n")
                    .unwrap()
                - 23);
        comp[at + 4] ^= 0x10;
        assert!(parse_pcd(&comp, 100).is_err());
    }
}

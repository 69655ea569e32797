//! Reader for PLY vertex clouds and triangle meshes (`ascii`, `binary_little_endian`,
//! `binary_big_endian`), and a coloured-point writer.
//!
//! Written here so that element counts are checked against the body before they size any
//! allocation. Vertices need `x y z`; other vertex properties are skipped. Faces (a list
//! property) are read as triangle fans when asked for, for the synthetic-scene meshes.

use crate::perception::cloud::PointCloud;
use crate::perception::error::CloudError;

#[derive(Debug, Clone, Copy, PartialEq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(s: &str) -> Option<Scalar> {
        Some(match s {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }
    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }
}

#[derive(Debug, Clone)]
enum Property {
    Scalar(String, Scalar),
    List(String, Scalar, Scalar),
}

#[derive(Debug, Clone)]
struct Element {
    name: String,
    count: usize,
    props: Vec<Property>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Format {
    Ascii,
    Le,
    Be,
}

/// Vertices and (optionally) triangles read from a PLY file.
#[derive(Debug, Clone, Default)]
pub struct PlyData {
    pub vertices: Vec<[f64; 3]>,
    pub triangles: Vec<[u32; 3]>,
}

fn err(msg: impl Into<String>) -> CloudError {
    CloudError::PlyHeader(msg.into())
}

struct Cursor<'a> {
    bytes: &'a [u8],
    pos: usize,
    format: Format,
    tokens: std::str::SplitAsciiWhitespace<'a>,
}

impl<'a> Cursor<'a> {
    fn read(&mut self, t: Scalar) -> Result<f64, CloudError> {
        if self.format == Format::Ascii {
            let tok = self.tokens.next().ok_or(CloudError::Truncated {
                needed: 1,
                available: 0,
            })?;
            return tok
                .parse::<f64>()
                .map_err(|_| CloudError::BadValue(format!("{tok:?} is not a number")));
        }
        let n = t.size();
        if self.pos + n > self.bytes.len() {
            return Err(CloudError::Truncated {
                needed: self.pos + n,
                available: self.bytes.len(),
            });
        }
        let b = &self.bytes[self.pos..self.pos + n];
        self.pos += n;
        let mut a = [0u8; 8];
        a[..n].copy_from_slice(b);
        if self.format == Format::Be {
            a[..n].reverse();
        }
        Ok(match t {
            Scalar::I8 => a[0] as i8 as f64,
            Scalar::U8 => a[0] as f64,
            Scalar::I16 => i16::from_le_bytes([a[0], a[1]]) as f64,
            Scalar::U16 => u16::from_le_bytes([a[0], a[1]]) as f64,
            Scalar::I32 => i32::from_le_bytes([a[0], a[1], a[2], a[3]]) as f64,
            Scalar::U32 => u32::from_le_bytes([a[0], a[1], a[2], a[3]]) as f64,
            Scalar::F32 => f32::from_le_bytes([a[0], a[1], a[2], a[3]]) as f64,
            Scalar::F64 => f64::from_le_bytes(a),
        })
    }
}

/// The header: the body's format, the elements with their properties, and where the body
/// starts.
fn parse_header(bytes: &[u8]) -> Result<(Format, Vec<Element>, usize), CloudError> {
    if !bytes.starts_with(b"ply") {
        return Err(err("file does not start with \"ply\""));
    }
    let end_marker = b"end_header";
    let hdr_end = bytes
        .windows(end_marker.len())
        .position(|w| w == end_marker)
        .ok_or_else(|| err("no end_header line"))?;
    let mut body_start = hdr_end + end_marker.len();
    while body_start < bytes.len() && bytes[body_start] != b'\n' {
        body_start += 1;
    }
    body_start = (body_start + 1).min(bytes.len());
    let header = std::str::from_utf8(&bytes[..hdr_end]).map_err(|_| err("header is not text"))?;
    let mut format = None;
    let mut elements: Vec<Element> = Vec::new();
    for line in header.lines().skip(1) {
        let t: Vec<&str> = line.split_whitespace().collect();
        match t.first().copied() {
            Some("format") => {
                format = Some(match t.get(1).copied() {
                    Some("ascii") => Format::Ascii,
                    Some("binary_little_endian") => Format::Le,
                    Some("binary_big_endian") => Format::Be,
                    other => return Err(err(format!("unknown format {other:?}"))),
                })
            }
            Some("element") => {
                let name = t.get(1).ok_or_else(|| err("element without a name"))?;
                let count = t
                    .get(2)
                    .and_then(|c| c.parse::<usize>().ok())
                    .ok_or_else(|| err(format!("element {name} has no valid count")))?;
                elements.push(Element {
                    name: name.to_string(),
                    count,
                    props: Vec::new(),
                });
            }
            Some("property") => {
                let el = elements
                    .last_mut()
                    .ok_or_else(|| err("property before any element"))?;
                if t.get(1) == Some(&"list") {
                    let (Some(c), Some(i), Some(n)) = (
                        t.get(2).and_then(|s| Scalar::parse(s)),
                        t.get(3).and_then(|s| Scalar::parse(s)),
                        t.get(4),
                    ) else {
                        return Err(err(format!("bad list property line {line:?}")));
                    };
                    el.props.push(Property::List(n.to_string(), c, i));
                } else {
                    let (Some(s), Some(n)) = (t.get(1).and_then(|s| Scalar::parse(s)), t.get(2))
                    else {
                        return Err(err(format!("bad property line {line:?}")));
                    };
                    el.props.push(Property::Scalar(n.to_string(), s));
                }
            }
            _ => {}
        }
    }
    let format = format.ok_or_else(|| err("no format line"))?;
    Ok((format, elements, body_start))
}

/// Parses a PLY file held in memory.
///
/// # Errors
/// A malformed header, no vertex element or no x/y/z, a truncated body, or more than
/// `max_points` vertices.
pub fn parse_ply(bytes: &[u8], max_points: usize, want_faces: bool) -> Result<PlyData, CloudError> {
    let (format, elements, body_start) = parse_header(bytes)?;
    // Every entry must read something, or a claimed count would be looped over for nothing.
    if let Some(e) = elements.iter().find(|e| e.count > 0 && e.props.is_empty()) {
        return Err(err(format!(
            "element {} claims {} entries but has no properties",
            e.name, e.count
        )));
    }
    let vertex = elements
        .iter()
        .find(|e| e.name == "vertex")
        .ok_or_else(|| err("no vertex element"))?;
    if vertex.count > max_points {
        return Err(CloudError::TooManyPoints {
            points: vertex.count,
            limit: max_points,
        });
    }
    let slot = |n: &str| {
        vertex
            .props
            .iter()
            .position(|p| matches!(p, Property::Scalar(name, _) if name == n))
    };
    let xyz = [
        slot("x").ok_or(CloudError::MissingField("x"))?,
        slot("y").ok_or(CloudError::MissingField("y"))?,
        slot("z").ok_or(CloudError::MissingField("z"))?,
    ];
    let body = &bytes[body_start..];
    let text = if format == Format::Ascii {
        std::str::from_utf8(body)
            .map_err(|_| CloudError::BadValue("ascii body is not text".into()))?
    } else {
        ""
    };
    let mut cur = Cursor {
        bytes: body,
        pos: 0,
        format,
        tokens: text.split_ascii_whitespace(),
    };
    let mut out = PlyData::default();
    for el in &elements {
        let is_vertex = el.name == "vertex";
        let is_face = el.name == "face" && want_faces;
        if is_vertex && format != Format::Ascii {
            // Fixed-size records only when there are no lists: check the body first.
            if el.props.iter().all(|p| matches!(p, Property::Scalar(..))) {
                let rec: usize = el
                    .props
                    .iter()
                    .map(|p| match p {
                        Property::Scalar(_, s) => s.size(),
                        Property::List(..) => 0,
                    })
                    .sum();
                let needed = el.count.saturating_mul(rec);
                if body.len() - cur.pos < needed {
                    return Err(CloudError::Truncated {
                        needed,
                        available: body.len() - cur.pos,
                    });
                }
            }
        }
        if is_vertex {
            out.vertices.reserve(el.count.min(body.len()));
        }
        for _ in 0..el.count {
            let mut v = [0f64; 3];
            for (pi, p) in el.props.iter().enumerate() {
                match p {
                    Property::Scalar(_, s) => {
                        let val = cur.read(*s)?;
                        if is_vertex {
                            for k in 0..3 {
                                if xyz[k] == pi {
                                    v[k] = val;
                                }
                            }
                        }
                    }
                    Property::List(name, c, i) => {
                        let n = cur.read(*c)?;
                        if !(0.0..=1024.0).contains(&n) {
                            return Err(CloudError::BadValue(format!(
                                "list {name} has length {n}"
                            )));
                        }
                        let n = n as usize;
                        let mut idx = Vec::with_capacity(n);
                        for _ in 0..n {
                            idx.push(cur.read(*i)?);
                        }
                        if is_face && (name == "vertex_indices" || name == "vertex_index") {
                            for k in 1..n.saturating_sub(1) {
                                let tri = [idx[0], idx[k], idx[k + 1]];
                                if tri.iter().any(|&t| t < 0.0) {
                                    return Err(CloudError::BadValue("negative face index".into()));
                                }
                                out.triangles.push(tri.map(|t| t as u32));
                            }
                        }
                    }
                }
            }
            if is_vertex {
                out.vertices.push(v);
            }
        }
    }
    if want_faces {
        let n = out.vertices.len() as u32;
        if out.triangles.iter().flatten().any(|&i| i >= n) {
            return Err(CloudError::BadValue(
                "face index past the vertex count".into(),
            ));
        }
    }
    Ok(out)
}

/// Reads the vertices of a PLY file as an unorganized cloud.
///
/// # Errors
/// See [`parse_ply`].
pub fn parse_ply_cloud(bytes: &[u8], max_points: usize) -> Result<PointCloud, CloudError> {
    let d = parse_ply(bytes, max_points, false)?;
    Ok(PointCloud::unorganized(
        d.vertices
            .iter()
            .map(|v| [v[0] as f32, v[1] as f32, v[2] as f32])
            .collect(),
    ))
}

/// Writes coloured points as an ascii PLY (x y z red green blue).
pub fn write_colored_ply(points: &[([f64; 3], [u8; 3])]) -> String {
    let mut s = format!(
        "ply\nformat ascii 1.0\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n",
        points.len()
    );
    for (p, c) in points {
        s.push_str(&format!(
            "{} {} {} {} {} {}\n",
            p[0] as f32, p[1] as f32, p[2] as f32, c[0], c[1], c[2]
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ascii_and_binary_vertices() {
        let a = "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n1 2 3 9\n4 5 6 9\n3 0 1 1\n";
        let c = parse_ply_cloud(a.as_bytes(), 10).unwrap();
        assert_eq!(c.points, vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]);
        let mut b = b"ply\nformat binary_little_endian 1.0\nelement vertex 2\nproperty double x\nproperty float y\nproperty float z\nend_header\n".to_vec();
        for (x, y, z) in [(1.0f64, 2.0f32, 3.0f32), (4.0, 5.0, 6.0)] {
            b.extend_from_slice(&x.to_le_bytes());
            b.extend_from_slice(&y.to_le_bytes());
            b.extend_from_slice(&z.to_le_bytes());
        }
        let c = parse_ply_cloud(&b, 10).unwrap();
        assert_eq!(c.points, vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]);
        // Truncated binary body and a count over the limit.
        assert!(matches!(
            parse_ply_cloud(&b[..b.len() - 3], 10),
            Err(CloudError::Truncated { .. })
        ));
        assert!(matches!(
            parse_ply_cloud(&b, 1),
            Err(CloudError::TooManyPoints { .. })
        ));
    }

    #[test]
    fn faces_become_triangles_and_bad_headers_are_named() {
        let a = "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n";
        let d = parse_ply(a.as_bytes(), 10, true).unwrap();
        assert_eq!(d.triangles, vec![[0, 1, 2], [0, 2, 3]]);
        assert!(matches!(
            parse_ply(
                b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n1\n",
                10,
                false
            ),
            Err(CloudError::MissingField("y"))
        ));
        assert!(parse_ply(b"plx", 10, false).is_err());
        let huge = "ply\nformat binary_little_endian 1.0\nelement vertex 4000000000\nproperty float x\nproperty float y\nproperty float z\nend_header\n";
        assert!(parse_ply(huge.as_bytes(), usize::MAX, false).is_err());
    }

    #[test]
    fn an_element_without_properties_cannot_claim_entries() {
        let text = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nelement face 4000000000\nend_header\n0 0 1\n";
        let e = parse_ply(text.as_bytes(), 10, true).unwrap_err();
        assert!(e.to_string().contains("no properties"), "{e}");
    }
}

//! ROS sensor messages as camera drivers publish them, turned into the library's cloud:
//! `sensor_msgs/PointCloud2` with any field layout (x y z among rgb, intensity or padding, at
//! any `point_step`, either byte order, organized or not) and a depth `sensor_msgs/Image`
//! (`16UC1`/`mono16` millimetres, `32FC1` metres) with `sensor_msgs/CameraInfo`'s K. Also the
//! ROS 1 wire format of those three messages (what `rosbag` records), so that a file of one
//! serialized message reads like a PCD, and their ROS 2 CDR form (what MCAP files hold), with
//! `sensor_msgs/JointState` and `tf2_msgs/TFMessage` for the bag reader. Every layout error
//! names the field that is wrong.

use crate::perception::cloud::{Intrinsics, PointCloud};
use crate::perception::io::depth_png::depth_to_cloud;
use crate::perception::io::wire::WireReader;
pub use crate::perception::io::wire::{Encoding, Header};

/// `sensor_msgs/PointField` datatypes.
pub mod datatype {
    pub const INT8: u8 = 1;
    pub const UINT8: u8 = 2;
    pub const INT16: u8 = 3;
    pub const UINT16: u8 = 4;
    pub const INT32: u8 = 5;
    pub const UINT32: u8 = 6;
    pub const FLOAT32: u8 = 7;
    pub const FLOAT64: u8 = 8;
}

/// Bytes of one value of a `PointField` datatype; `None` for an unknown one.
pub fn datatype_size(dt: u8) -> Option<usize> {
    use datatype::*;
    match dt {
        INT8 | UINT8 => Some(1),
        INT16 | UINT16 => Some(2),
        INT32 | UINT32 | FLOAT32 => Some(4),
        FLOAT64 => Some(8),
        _ => None,
    }
}

/// A layout or content error of a ROS message: the field (as the message names it, e.g.
/// `fields[2].offset`, `row_step`, `encoding`) and what is wrong with it.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{field}: {message}")]
pub struct RosError {
    pub field: String,
    pub message: String,
}

fn err(field: impl Into<String>, message: impl Into<String>) -> RosError {
    RosError {
        field: field.into(),
        message: message.into(),
    }
}

/// `sensor_msgs/PointField`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PointField {
    pub name: String,
    pub offset: u32,
    pub datatype: u8,
    pub count: u32,
}

/// `sensor_msgs/PointCloud2` without its header (the frame is the caller's `base_from_camera`).
#[derive(Debug, Clone, PartialEq)]
pub struct PointCloud2 {
    pub height: u32,
    pub width: u32,
    pub fields: Vec<PointField>,
    pub is_bigendian: bool,
    pub point_step: u32,
    pub row_step: u32,
    pub data: Vec<u8>,
    pub is_dense: bool,
}

/// A borrowed `sensor_msgs/PointCloud2` (what a conversion reads; `is_dense` is not needed).
#[derive(Debug, Clone, Copy)]
pub struct PointCloud2View<'a> {
    pub height: u32,
    pub width: u32,
    pub fields: &'a [PointField],
    pub is_bigendian: bool,
    pub point_step: u32,
    pub row_step: u32,
    pub data: &'a [u8],
}

impl PointCloud2 {
    pub fn view(&self) -> PointCloud2View<'_> {
        PointCloud2View {
            height: self.height,
            width: self.width,
            fields: &self.fields,
            is_bigendian: self.is_bigendian,
            point_step: self.point_step,
            row_step: self.row_step,
            data: &self.data,
        }
    }

    /// See [`PointCloud2View::to_cloud`].
    ///
    /// # Errors
    /// As there.
    pub fn to_cloud(
        &self,
        intrinsics: Option<Intrinsics>,
        max_points: usize,
    ) -> Result<PointCloud, RosError> {
        self.view().to_cloud(intrinsics, max_points)
    }
}

/// A borrowed depth `sensor_msgs/Image`.
#[derive(Debug, Clone, Copy)]
pub struct ImageView<'a> {
    pub height: u32,
    pub width: u32,
    pub encoding: &'a str,
    pub is_bigendian: bool,
    pub step: u32,
    pub data: &'a [u8],
}

impl Image {
    pub fn view(&self) -> ImageView<'_> {
        ImageView {
            height: self.height,
            width: self.width,
            encoding: &self.encoding,
            is_bigendian: self.is_bigendian,
            step: self.step,
            data: &self.data,
        }
    }

    /// See [`ImageView::to_cloud`].
    ///
    /// # Errors
    /// As there.
    pub fn to_cloud(&self, k: Intrinsics, max_points: usize) -> Result<PointCloud, RosError> {
        self.view().to_cloud(k, max_points)
    }
}

/// `sensor_msgs/Image` without its header.
#[derive(Debug, Clone, PartialEq)]
pub struct Image {
    pub height: u32,
    pub width: u32,
    pub encoding: String,
    pub is_bigendian: bool,
    pub step: u32,
    pub data: Vec<u8>,
}

/// The part of `sensor_msgs/CameraInfo` the library uses.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraInfo {
    pub height: u32,
    pub width: u32,
    /// Row-major 3x3 intrinsic matrix [fx 0 cx; 0 fy cy; 0 0 1].
    pub k: [f64; 9],
}

impl CameraInfo {
    /// The pinhole intrinsics of K.
    ///
    /// # Errors
    /// A K that is not a pinhole matrix (zero or negative focal lengths, skew, a last row that
    /// is not 0 0 1, non-finite entries).
    pub fn intrinsics(&self) -> Result<Intrinsics, RosError> {
        intrinsics_from_k(&self.k, "k")
    }
}

/// Pinhole intrinsics from a row-major 3x3 K, checked.
///
/// # Errors
/// As [`CameraInfo::intrinsics`], naming `field`.
pub fn intrinsics_from_k(k: &[f64], field: &str) -> Result<Intrinsics, RosError> {
    if k.len() != 9 {
        return Err(err(field, format!("{} values, K has 9", k.len())));
    }
    if k.iter().any(|v| !v.is_finite()) {
        return Err(err(field, "a value is not finite"));
    }
    if k[1] != 0.0 || k[3] != 0.0 || k[6] != 0.0 || k[7] != 0.0 || k[8] != 1.0 {
        return Err(err(
            field,
            format!(
                "not a pinhole matrix [fx 0 cx; 0 fy cy; 0 0 1]: {:?} (an uncalibrated camera sends zeros)",
                k
            ),
        ));
    }
    let i = Intrinsics {
        fx: k[0],
        fy: k[4],
        cx: k[2],
        cy: k[5],
    };
    i.validate().map_err(|e| err(field, e.to_string()))?;
    Ok(i)
}

/// Where a coordinate lies in a point: byte offset, datatype.
#[derive(Debug, Clone, Copy)]
struct Coord {
    offset: usize,
    datatype: u8,
}

fn find_coord(fields: &[PointField], name: &str, point_step: usize) -> Result<Coord, RosError> {
    let Some((i, f)) = fields.iter().enumerate().find(|(_, f)| f.name == name) else {
        let names: Vec<&str> = fields.iter().map(|f| f.name.as_str()).collect();
        return Err(err(
            "fields",
            format!("no field named {name:?} (the cloud has {names:?})"),
        ));
    };
    let at = |what: &str| format!("fields[{i}].{what}");
    if f.datatype != datatype::FLOAT32 && f.datatype != datatype::FLOAT64 {
        return Err(err(
            at("datatype"),
            format!(
                "{name} has datatype {}, expected FLOAT32 (7) or FLOAT64 (8)",
                f.datatype
            ),
        ));
    }
    if f.count == 0 {
        return Err(err(at("count"), format!("{name} has count 0")));
    }
    let size = datatype_size(f.datatype).unwrap_or(4);
    let end = f.offset as usize + size;
    if end > point_step {
        return Err(err(
            at("offset"),
            format!(
                "{name} at offset {} ({size} bytes) ends at byte {end}, past point_step {point_step}",
                f.offset
            ),
        ));
    }
    Ok(Coord {
        offset: f.offset as usize,
        datatype: f.datatype,
    })
}

impl PointCloud2View<'_> {
    /// The x y z of every point as a cloud in the camera frame: organized when `height > 1`
    /// (width x height, row by row), unorganized otherwise; non-finite coordinates become
    /// "no depth". Other fields are skipped. `intrinsics` are attached (a PointCloud2 carries
    /// none; an organized cloud without them has them fitted).
    ///
    /// # Errors
    /// A missing x, y or z field, a field past `point_step`, a `row_step` shorter than a row, a
    /// data length that is not `row_step * height`, an empty or oversized cloud, an infinite
    /// coordinate.
    pub fn to_cloud(
        &self,
        intrinsics: Option<Intrinsics>,
        max_points: usize,
    ) -> Result<PointCloud, RosError> {
        let (w, h) = (self.width as usize, self.height as usize);
        if w == 0 || h == 0 {
            return Err(err(
                "width",
                format!("width {w} x height {h}: the cloud is empty"),
            ));
        }
        let n = w
            .checked_mul(h)
            .filter(|&n| n <= max_points)
            .ok_or_else(|| {
                err(
                    "width",
                    format!("width {w} x height {h} is over the max_points limit of {max_points}"),
                )
            })?;
        let step = self.point_step as usize;
        if step == 0 {
            return Err(err("point_step", "0: every point needs its bytes"));
        }
        let xyz = [
            find_coord(self.fields, "x", step)?,
            find_coord(self.fields, "y", step)?,
            find_coord(self.fields, "z", step)?,
        ];
        let row = self.row_step as usize;
        let row_bytes = w
            .checked_mul(step)
            .ok_or_else(|| err("point_step", "overflows"))?;
        if row < row_bytes {
            return Err(err(
                "row_step",
                format!("{row} bytes, shorter than width {w} x point_step {step} = {row_bytes}"),
            ));
        }
        let expected = row
            .checked_mul(h)
            .ok_or_else(|| err("row_step", "overflows"))?;
        if self.data.len() != expected {
            return Err(err(
                "data",
                format!(
                    "{} bytes, but row_step {row} x height {h} = {expected}",
                    self.data.len()
                ),
            ));
        }
        let big = self.is_bigendian;
        let read = |b: &[u8], c: Coord| -> f32 {
            let o = c.offset;
            if c.datatype == datatype::FLOAT32 {
                f32_in(&b[o..o + 4], big)
            } else {
                let mut a = [0u8; 8];
                a.copy_from_slice(&b[o..o + 8]);
                (if big {
                    f64::from_be_bytes(a)
                } else {
                    f64::from_le_bytes(a)
                }) as f32
            }
        };
        let mut points = Vec::with_capacity(n);
        for r in 0..h {
            let line = &self.data[r * row..r * row + row_bytes];
            for (k, b) in line.chunks_exact(step).enumerate() {
                let p = [read(b, xyz[0]), read(b, xyz[1]), read(b, xyz[2])];
                if p.iter().any(|v| v.is_infinite()) {
                    return Err(err(
                        "data",
                        format!(
                            "point {} (row {r}, column {k}) has an infinite coordinate",
                            r * w + k
                        ),
                    ));
                }
                points.push(if p.iter().all(|v| v.is_finite()) {
                    p
                } else {
                    [f32::NAN; 3]
                });
            }
        }
        Ok(PointCloud {
            points,
            width: w,
            height: h,
            intrinsics,
        })
    }
}

impl ImageView<'_> {
    /// The depth image back-projected through `k` into an organized cloud. `16UC1` and
    /// `mono16` are millimetres (0 = no depth), `32FC1` metres (0 or NaN = no depth).
    ///
    /// # Errors
    /// Another encoding, a `step` shorter than a row, a data length that is not
    /// `step * height`, an empty or oversized image, an infinite depth.
    pub fn to_cloud(&self, k: Intrinsics, max_points: usize) -> Result<PointCloud, RosError> {
        let (w, h) = (self.width as usize, self.height as usize);
        if w == 0 || h == 0 {
            return Err(err(
                "width",
                format!("width {w} x height {h}: the image is empty"),
            ));
        }
        if w.checked_mul(h).is_none_or(|n| n > max_points) {
            return Err(err(
                "width",
                format!("width {w} x height {h} is over the max_points limit of {max_points}"),
            ));
        }
        let bytes_per_pixel = match self.encoding {
            "16UC1" | "mono16" => 2,
            "32FC1" => 4,
            other => {
                return Err(err(
                    "encoding",
                    format!(
                        "{other:?} is not a depth encoding: send 16UC1 (millimetres) or 32FC1 (metres)"
                    ),
                ));
            }
        };
        let step = self.step as usize;
        if step < w * bytes_per_pixel {
            return Err(err(
                "step",
                format!(
                    "{step} bytes, shorter than width {w} x {bytes_per_pixel} bytes ({})",
                    self.encoding
                ),
            ));
        }
        if self.data.len() != step * h {
            return Err(err(
                "data",
                format!(
                    "{} bytes, but step {step} x height {h} = {}",
                    self.data.len(),
                    step * h
                ),
            ));
        }
        let big = self.is_bigendian;
        let mut depth_m = Vec::with_capacity(w * h);
        for r in 0..h {
            let line = &self.data[r * step..r * step + w * bytes_per_pixel];
            if bytes_per_pixel == 2 {
                depth_m.extend(line.chunks_exact(2).map(|b| {
                    let mm = if big {
                        u16::from_be_bytes([b[0], b[1]])
                    } else {
                        u16::from_le_bytes([b[0], b[1]])
                    };
                    mm as f32 * 1e-3
                }));
            } else {
                depth_m.extend(line.chunks_exact(4).map(|b| f32_in(b, big)));
            }
        }
        depth_to_cloud(&depth_m, w, h, k).map_err(|e| err("data", e.to_string()))
    }
}

impl PointCloud2 {
    /// Decodes a serialized `sensor_msgs/PointCloud2` with its header.
    ///
    /// # Errors
    /// Bytes that end before the message does, names that are not UTF-8, more than 64 fields.
    pub fn decode(bytes: &[u8], encoding: Encoding) -> Result<(Header, PointCloud2), RosError> {
        let mut r = WireReader::new(bytes, encoding, "sensor_msgs/PointCloud2")?;
        let header = r.header()?;
        let height = r.u32("height")?;
        let width = r.u32("width")?;
        let n_fields = r.len("fields")?;
        if n_fields > 64 {
            return Err(err(
                "fields",
                format!("{n_fields} fields: not a point layout"),
            ));
        }
        let mut fields = Vec::with_capacity(n_fields);
        for _ in 0..n_fields {
            fields.push(PointField {
                name: r.string("fields.name")?,
                offset: r.u32("fields.offset")?,
                datatype: r.u8("fields.datatype")?,
                count: r.u32("fields.count")?,
            });
        }
        let is_bigendian = r.bool("is_bigendian")?;
        let point_step = r.u32("point_step")?;
        let row_step = r.u32("row_step")?;
        let data = r.bytes("data")?.to_vec();
        let is_dense = r.bool("is_dense")?;
        let cloud = PointCloud2 {
            height,
            width,
            fields,
            is_bigendian,
            point_step,
            row_step,
            data,
            is_dense,
        };
        Ok((header, cloud))
    }

    /// Decodes a ROS 1 serialized `sensor_msgs/PointCloud2`.
    ///
    /// # Errors
    /// As [`PointCloud2::decode`].
    pub fn from_ros1(bytes: &[u8]) -> Result<PointCloud2, RosError> {
        Ok(Self::decode(bytes, Encoding::Ros1)?.1)
    }

    /// The ROS 1 serialization (header with an empty frame and zero stamp).
    pub fn to_ros1(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(self.data.len() + 128);
        put_header(&mut out);
        put_u32(&mut out, self.height);
        put_u32(&mut out, self.width);
        put_u32(&mut out, self.fields.len() as u32);
        for f in &self.fields {
            put_bytes(&mut out, f.name.as_bytes());
            put_u32(&mut out, f.offset);
            out.push(f.datatype);
            put_u32(&mut out, f.count);
        }
        out.push(self.is_bigendian as u8);
        put_u32(&mut out, self.point_step);
        put_u32(&mut out, self.row_step);
        put_bytes(&mut out, &self.data);
        out.push(self.is_dense as u8);
        out
    }
}

impl Image {
    /// Decodes a serialized `sensor_msgs/Image` with its header.
    ///
    /// # Errors
    /// Bytes that end before the message does.
    pub fn decode(bytes: &[u8], encoding: Encoding) -> Result<(Header, Image), RosError> {
        let mut r = WireReader::new(bytes, encoding, "sensor_msgs/Image")?;
        let header = r.header()?;
        let image = Image {
            height: r.u32("height")?,
            width: r.u32("width")?,
            encoding: r.string("encoding")?,
            is_bigendian: r.bool("is_bigendian")?,
            step: r.u32("step")?,
            data: r.bytes("data")?.to_vec(),
        };
        Ok((header, image))
    }

    /// Decodes a ROS 1 serialized `sensor_msgs/Image`.
    ///
    /// # Errors
    /// As [`Image::decode`].
    pub fn from_ros1(bytes: &[u8]) -> Result<Image, RosError> {
        Ok(Self::decode(bytes, Encoding::Ros1)?.1)
    }

    /// The ROS 1 serialization (header with an empty frame and zero stamp).
    pub fn to_ros1(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(self.data.len() + 64);
        put_header(&mut out);
        put_u32(&mut out, self.height);
        put_u32(&mut out, self.width);
        put_bytes(&mut out, self.encoding.as_bytes());
        out.push(self.is_bigendian as u8);
        put_u32(&mut out, self.step);
        put_bytes(&mut out, &self.data);
        out
    }
}

impl CameraInfo {
    /// Decodes a serialized `sensor_msgs/CameraInfo` (height, width, D skipped, K; the rest is
    /// not needed) with its header.
    ///
    /// # Errors
    /// Bytes that end before K does.
    pub fn decode(bytes: &[u8], encoding: Encoding) -> Result<(Header, CameraInfo), RosError> {
        let mut r = WireReader::new(bytes, encoding, "sensor_msgs/CameraInfo")?;
        let header = r.header()?;
        let height = r.u32("height")?;
        let width = r.u32("width")?;
        r.string("distortion_model")?;
        r.f64s("D")?;
        let mut k = [0.0; 9];
        for v in &mut k {
            *v = r.f64("K")?;
        }
        Ok((header, CameraInfo { height, width, k }))
    }

    /// Decodes a ROS 1 serialized `sensor_msgs/CameraInfo`.
    ///
    /// # Errors
    /// As [`CameraInfo::decode`].
    pub fn from_ros1(bytes: &[u8]) -> Result<CameraInfo, RosError> {
        Ok(Self::decode(bytes, Encoding::Ros1)?.1)
    }
}

/// `sensor_msgs/JointState`'s names and positions (velocities and efforts are not needed).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct JointState {
    pub name: Vec<String>,
    pub position: Vec<f64>,
}

impl JointState {
    /// Decodes a serialized `sensor_msgs/JointState` with its header.
    ///
    /// # Errors
    /// Bytes that end before the positions do; a position count that differs from the names'.
    pub fn decode(bytes: &[u8], encoding: Encoding) -> Result<(Header, JointState), RosError> {
        let mut r = WireReader::new(bytes, encoding, "sensor_msgs/JointState")?;
        let header = r.header()?;
        let name = r.strings("name")?;
        let position = r.f64s("position")?;
        if position.len() != name.len() {
            return Err(err(
                "position",
                format!(
                    "{} positions for {} joint names",
                    position.len(),
                    name.len()
                ),
            ));
        }
        Ok((header, JointState { name, position }))
    }
}

/// One `geometry_msgs/TransformStamped`: `parent_from_child` maps points of the child frame
/// into the parent (`header.frame_id`).
#[derive(Debug, Clone, PartialEq)]
pub struct Transform {
    pub stamp_ns: i64,
    pub parent: String,
    pub child: String,
    pub translation_m: [f64; 3],
    /// x y z w.
    pub rotation_xyzw: [f64; 4],
}

/// Decodes a serialized `tf2_msgs/TFMessage` (`/tf`, `/tf_static`).
///
/// # Errors
/// Bytes that end before the transforms do; a non-finite value or a zero quaternion.
pub fn decode_tf(bytes: &[u8], encoding: Encoding) -> Result<Vec<Transform>, RosError> {
    let mut r = WireReader::new(bytes, encoding, "tf2_msgs/TFMessage")?;
    let n = r.len("transforms")?;
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        let header = r.header()?;
        let child = r.string("transforms.child_frame_id")?;
        let mut t = [0.0; 3];
        for v in &mut t {
            *v = r.f64("transforms.transform.translation")?;
        }
        let mut q = [0.0; 4];
        for v in &mut q {
            *v = r.f64("transforms.transform.rotation")?;
        }
        let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
        if !t.iter().chain(&q).all(|v| v.is_finite()) || norm < 1e-9 {
            return Err(err(
                format!("transforms[{i}].transform"),
                format!("{child}: not a rigid transform (t {t:?}, q {q:?})"),
            ));
        }
        out.push(Transform {
            stamp_ns: header.stamp_ns,
            parent: header.frame_id,
            child,
            translation_m: t,
            rotation_xyzw: q,
        });
    }
    Ok(out)
}

/// The f32 in the first 4 bytes of `b`, in the message's byte order.
fn f32_in(b: &[u8], big_endian: bool) -> f32 {
    let a = [b[0], b[1], b[2], b[3]];
    if big_endian {
        f32::from_be_bytes(a)
    } else {
        f32::from_le_bytes(a)
    }
}

fn put_u32(out: &mut Vec<u8>, v: u32) {
    out.extend_from_slice(&v.to_le_bytes());
}

fn put_bytes(out: &mut Vec<u8>, b: &[u8]) {
    put_u32(out, b.len() as u32);
    out.extend_from_slice(b);
}

fn put_header(out: &mut Vec<u8>) {
    put_u32(out, 0);
    put_u32(out, 0);
    put_u32(out, 0);
    put_bytes(out, b"");
}

/// A Kinect driver's layout for a cloud: x y z as FLOAT32 at 0, 4, 8, rgb packed as FLOAT32
/// at 16, `point_step` 32 (as `openni_launch` publishes `depth_registered/points`), the bytes
/// in the requested order. NaN points stay NaN; rgb is grey.
pub fn kinect_layout(cloud: &PointCloud, big_endian: bool) -> PointCloud2 {
    let step = 32usize;
    let f = |name: &str, offset: u32| PointField {
        name: name.into(),
        offset,
        datatype: datatype::FLOAT32,
        count: 1,
    };
    let mut data = vec![0u8; cloud.points.len() * step];
    let rgb = f32::from_bits(0x0080_8080);
    for (p, b) in cloud.points.iter().zip(data.chunks_exact_mut(step)) {
        for (k, v) in [p[0], p[1], p[2], 1.0, rgb].into_iter().enumerate() {
            let bytes = if big_endian {
                v.to_be_bytes()
            } else {
                v.to_le_bytes()
            };
            b[4 * k..4 * k + 4].copy_from_slice(&bytes);
        }
    }
    PointCloud2 {
        height: cloud.height as u32,
        width: cloud.width as u32,
        fields: vec![f("x", 0), f("y", 4), f("z", 8), f("rgb", 16)],
        is_bigendian: big_endian,
        point_step: step as u32,
        row_step: (cloud.width * step) as u32,
        data,
        is_dense: cloud.points.iter().all(crate::perception::cloud::is_finite),
    }
}

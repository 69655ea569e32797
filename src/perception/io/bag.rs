//! Recorded ROS data read as camera frames: ROS 1 `.bag` files (through the `rosbag` crate;
//! uncompressed, bz2 or lz4 chunks) and MCAP files (through `mcap`: what `ros2 bag record -s
//! mcap` writes, CDR-encoded, or ROS 1-encoded channels). A topic of `sensor_msgs/PointCloud2`
//! or depth `sensor_msgs/Image` gives the frames; `sensor_msgs/CameraInfo` their intrinsics,
//! `sensor_msgs/JointState` the robot state and `/tf` + `/tf_static` the camera's pose in the
//! robot's base frame, each the latest one recorded before the frame. Frames can be thinned to
//! every Nth and cut to a time range. Nothing here knows about detection or planning.

use std::collections::HashMap;
use std::ops::ControlFlow;
use std::path::Path;

use crate::geometry::{Iso3, Real};
use crate::perception::cloud::{Intrinsics, PointCloud};
use crate::perception::io::ros::{
    CameraInfo, Image, JointState, PointCloud2, RosError, Transform, decode_tf,
};
use crate::perception::io::wire::{Encoding, Header};

/// A bag that cannot be read, or a frame that cannot be made from it.
#[derive(Debug, thiserror::Error)]
pub enum BagError {
    #[error("cannot open {path}: {message}")]
    Open { path: String, message: String },
    #[error("{path} is not a readable {format} file: {message}")]
    Format {
        path: String,
        format: &'static str,
        message: String,
    },
    #[error("{path}: unknown bag type (expected .bag for ROS 1 or .mcap)")]
    UnknownType { path: String },
    #[error("no message on topic {topic:?}; the file's topics: {available}")]
    NoTopic { topic: String, available: String },
    #[error(
        "topic {topic:?} carries {type_name}, not sensor_msgs/PointCloud2 or sensor_msgs/Image"
    )]
    Type { topic: String, type_name: String },
    #[error("topic {topic:?} is encoded as {encoding:?}, not ros1 or cdr")]
    MessageEncoding { topic: String, encoding: String },
    #[error("topic {topic:?} at {stamp_s:.3} s: {source}")]
    Message {
        topic: String,
        stamp_s: f64,
        #[source]
        source: RosError,
    },
    #[error("frame {index} of {topic:?}: {message}")]
    Frame {
        topic: String,
        index: usize,
        message: String,
    },
    #[error("{0}")]
    Options(String),
}

/// One message as the file holds it.
#[derive(Debug, Clone, Copy)]
pub struct BagMessage<'a> {
    pub topic: &'a str,
    /// The ROS type with ROS 2's `/msg/` dropped (`sensor_msgs/PointCloud2`).
    pub type_name: &'a str,
    pub encoding: Option<Encoding>,
    /// The encoding's name as the file gives it (for errors).
    pub encoding_name: &'a str,
    pub log_time_ns: u64,
    pub data: &'a [u8],
}

fn ros1_type(name: &str) -> String {
    name.replace("/msg/", "/")
}

fn map_file(path: &Path) -> Result<memmap2::Mmap, BagError> {
    let open = |e: std::io::Error| BagError::Open {
        path: path.display().to_string(),
        message: e.to_string(),
    };
    let file = std::fs::File::open(path).map_err(open)?;
    // SAFETY: the map is read only and lives while the file is read; a file truncated by
    // another process while it is mapped is outside what a reader can guard against (the
    // `rosbag` crate maps its files the same way).
    unsafe { memmap2::Mmap::map(&file) }.map_err(open)
}

/// Calls `f` on every message of a `.bag` or `.mcap` file in the order it is stored (the
/// order of recording), until `f` breaks.
///
/// # Errors
/// The file cannot be opened, is not of its type, or a record in it is malformed; `f`'s own
/// errors.
pub fn for_each_message(
    path: &Path,
    mut f: impl FnMut(BagMessage<'_>) -> Result<ControlFlow<()>, BagError>,
) -> Result<(), BagError> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(|e| e.to_ascii_lowercase())
        .unwrap_or_default();
    let format_err = |format: &'static str, message: String| BagError::Format {
        path: path.display().to_string(),
        format,
        message,
    };
    match ext.as_str() {
        "bag" => {
            // The crate slices the file up to the header's index position unchecked: a bag
            // cut short, or one never closed (index_pos 0), is refused here first.
            let map = map_file(path)?;
            ros1_check_index_pos(&map).map_err(|m| format_err("ROS 1 bag", m))?;
            drop(map);
            // A malformed record deep inside the crate can still panic; it becomes a format
            // error. A panic of `f` itself is not the file's fault: it is carried out of the
            // guard and resumed.
            let mut f_panic = None;
            let run = std::panic::AssertUnwindSafe(|| -> Result<(), BagError> {
                let bag = rosbag::RosBag::new(path).map_err(|e| BagError::Open {
                    path: path.display().to_string(),
                    message: e.to_string(),
                })?;
                let mut conns: HashMap<u32, (String, String)> = HashMap::new();
                for rec in bag.chunk_records() {
                    let rec = rec.map_err(|e| format_err("ROS 1 bag", e.to_string()))?;
                    let rosbag::ChunkRecord::Chunk(chunk) = rec else {
                        continue;
                    };
                    for m in chunk.messages() {
                        match m.map_err(|e| format_err("ROS 1 bag", e.to_string()))? {
                            rosbag::MessageRecord::Connection(c) => {
                                conns.insert(c.id, (c.topic.to_string(), c.tp.to_string()));
                            }
                            rosbag::MessageRecord::MessageData(d) => {
                                let Some((topic, tp)) = conns.get(&d.conn_id) else {
                                    return Err(format_err(
                                        "ROS 1 bag",
                                        format!("message of unknown connection {}", d.conn_id),
                                    ));
                                };
                                let msg = BagMessage {
                                    topic,
                                    type_name: tp,
                                    encoding: Some(Encoding::Ros1),
                                    encoding_name: "ros1",
                                    log_time_ns: d.time,
                                    data: d.data,
                                };
                                let step =
                                    std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                                        f(msg)
                                    }));
                                match step {
                                    Ok(r) => {
                                        if r?.is_break() {
                                            return Ok(());
                                        }
                                    }
                                    Err(payload) => {
                                        f_panic = Some(payload);
                                        return Ok(());
                                    }
                                }
                            }
                        }
                    }
                }
                Ok(())
            });
            let r = std::panic::catch_unwind(run).unwrap_or_else(|_| {
                Err(format_err(
                    "ROS 1 bag",
                    "a malformed record (the reader gave up)".into(),
                ))
            });
            if let Some(payload) = f_panic {
                std::panic::resume_unwind(payload);
            }
            r
        }
        "mcap" => {
            let map = map_file(path)?;
            let stream =
                mcap::MessageStream::new(&map).map_err(|e| format_err("MCAP", e.to_string()))?;
            for m in stream {
                let m = m.map_err(|e| format_err("MCAP", e.to_string()))?;
                let schema = m
                    .channel
                    .schema
                    .as_ref()
                    .map(|s| ros1_type(&s.name))
                    .unwrap_or_default();
                let msg = BagMessage {
                    topic: &m.channel.topic,
                    type_name: &schema,
                    encoding: Encoding::from_mcap(&m.channel.message_encoding),
                    encoding_name: &m.channel.message_encoding,
                    log_time_ns: m.log_time,
                    data: &m.data,
                };
                if f(msg)?.is_break() {
                    return Ok(());
                }
            }
            Ok(())
        }
        _ => Err(BagError::UnknownType {
            path: path.display().to_string(),
        }),
    }
}

/// Checks a ROS 1 bag's header record: its `index_pos` must lie past the header and within
/// the file.
fn ros1_check_index_pos(bytes: &[u8]) -> Result<(), String> {
    const MAGIC: &[u8] = b"#ROSBAG V2.0\n";
    if !bytes.starts_with(MAGIC) {
        return Err("no #ROSBAG V2.0 line at the start".into());
    }
    let u32_at = |at: usize| -> Result<usize, String> {
        bytes
            .get(at..at + 4)
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize)
            .ok_or_else(|| {
                format!(
                    "the file ends at byte {} inside the bag header",
                    bytes.len()
                )
            })
    };
    let mut at = MAGIC.len();
    let header_len = u32_at(at)?;
    at += 4;
    let header_end = at
        .checked_add(header_len)
        .filter(|&e| e <= bytes.len())
        .ok_or("the bag header runs past the end of the file")?;
    let mut index_pos = None;
    while at < header_end {
        let n = u32_at(at)?;
        at += 4;
        let field = bytes
            .get(at..at + n)
            .filter(|_| at + n <= header_end)
            .ok_or("a bag header field runs past the header")?;
        at += n;
        if let Some(v) = field.strip_prefix(b"index_pos=")
            && v.len() == 8
        {
            let mut a = [0u8; 8];
            a.copy_from_slice(v);
            index_pos = Some(u64::from_le_bytes(a));
        }
    }
    let data_len = u32_at(header_end)?;
    let start = header_end + 4 + data_len;
    match index_pos {
        None => Err("the bag header has no index_pos".into()),
        Some(0) => Err(
            "index_pos is 0: the bag was not closed (recording cut off); `rosbag reindex` mends it"
                .into(),
        ),
        Some(p) if (p as usize) < start || p as usize > bytes.len() => Err(format!(
            "index_pos {p} outside the file's {} bytes (cut short?)",
            bytes.len()
        )),
        Some(_) => Ok(()),
    }
}

/// Which frames to read and where the rest comes from.
#[derive(Debug, Clone)]
pub struct FrameOptions {
    /// The PointCloud2 or depth Image topic.
    pub topic: String,
    /// CameraInfo for a depth image (default: `camera_info` beside the image topic) and, when
    /// no intrinsics are given, for an organized cloud.
    pub camera_info_topic: Option<String>,
    pub joint_states_topic: String,
    /// The frame the camera's pose is wanted in.
    pub base_frame: String,
    /// Given intrinsics win over CameraInfo.
    pub intrinsics: Option<Intrinsics>,
    /// Every Nth frame of the topic (1: all).
    pub every: usize,
    /// Seconds from the file's first message: frames before `from_s` or after `to_s` are
    /// skipped.
    pub from_s: Option<Real>,
    pub to_s: Option<Real>,
    pub max_points: usize,
}

impl FrameOptions {
    /// The defaults of a Baxter recording: `/robot/joint_states`, base frame `base`.
    pub fn new(topic: &str) -> Self {
        FrameOptions {
            topic: topic.into(),
            camera_info_topic: None,
            joint_states_topic: "/robot/joint_states".into(),
            base_frame: "base".into(),
            intrinsics: None,
            every: 1,
            from_s: None,
            to_s: None,
            max_points: 2_000_000,
        }
    }

    fn camera_info_topic(&self) -> String {
        self.camera_info_topic
            .clone()
            .unwrap_or_else(|| match self.topic.rsplit_once('/') {
                Some((ns, _)) => format!("{ns}/camera_info"),
                None => "camera_info".into(),
            })
    }
}

/// One frame of the topic with what was recorded before it.
#[derive(Debug, Clone)]
pub struct Frame {
    /// The frame's place among the topic's messages (0-based, before thinning).
    pub index: usize,
    pub log_time_ns: u64,
    pub header: Header,
    pub cloud: PointCloud,
    /// The latest joint state recorded before the frame.
    pub joint_state: Option<JointState>,
    /// The camera frame (`header.frame_id`) in the base frame, from the latest transforms of
    /// `/tf` and `/tf_static` before the frame; `None` where they do not connect the two.
    pub base_from_camera: Option<Iso3>,
}

/// The transforms recorded so far, latest per child frame.
#[derive(Debug, Default, Clone)]
pub struct TfTree {
    parent_from_child: HashMap<String, Transform>,
}

impl TfTree {
    pub fn insert(&mut self, t: Transform) {
        self.parent_from_child.insert(t.child.clone(), t);
    }

    /// The root of `frame`'s tree and `frame` in it (at most 64 links; a cycle ends the walk).
    fn to_root(&self, frame: &str) -> (String, Iso3) {
        let mut pose = Iso3::identity();
        let mut at = frame.trim_start_matches('/').to_string();
        for _ in 0..64 {
            let Some(t) = self.parent_from_child.get(&at) else {
                break;
            };
            let [x, y, z] = t.translation_m;
            let [qx, qy, qz, qw] = t.rotation_xyzw;
            let step = Iso3::from_parts(
                nalgebra::Translation3::new(x, y, z),
                nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                    qw, qx, qy, qz,
                )),
            );
            pose = step * pose;
            at = t.parent.trim_start_matches('/').to_string();
        }
        (at, pose)
    }

    /// `target_from_source`: points of `source` in `target`, where both hang in one tree.
    pub fn lookup(&self, target: &str, source: &str) -> Option<Iso3> {
        let (root_s, root_from_source) = self.to_root(source);
        let (root_t, root_from_target) = self.to_root(target);
        (root_s == root_t).then(|| root_from_target.inverse() * root_from_source)
    }
}

/// Reads the frames of `opts.topic` from a bag, calling `f` on each selected one (or on the
/// error that frame gave) in recording order, until `f` breaks.
///
/// # Errors
/// As [`for_each_message`]; no message on the topic (naming the topics there are); a topic of
/// another type or encoding.
pub fn for_each_frame(
    path: &Path,
    opts: &FrameOptions,
    mut f: impl FnMut(Result<Frame, BagError>) -> ControlFlow<()>,
) -> Result<(), BagError> {
    if opts.every == 0 {
        return Err(BagError::Options("every must be at least 1".into()));
    }
    let info_topic = opts.camera_info_topic();
    let mut first_ns: Option<u64> = None;
    let mut topics: Vec<String> = Vec::new();
    let mut index = 0usize;
    let mut info: Option<CameraInfo> = None;
    let mut joints: Option<JointState> = None;
    let mut tf = TfTree::default();
    let stamp_s = |ns: u64| ns as Real * 1e-9;
    for_each_message(path, |m| {
        let t0 = *first_ns.get_or_insert(m.log_time_ns);
        if !topics.iter().any(|t| t == m.topic) {
            topics.push(m.topic.to_string());
        }
        let decode_err = |source: RosError| BagError::Message {
            topic: m.topic.to_string(),
            stamp_s: stamp_s(m.log_time_ns),
            source,
        };
        let is_frame_topic = m.topic == opts.topic;
        let aux = m.topic == info_topic
            || m.topic == opts.joint_states_topic
            || m.topic == "/tf"
            || m.topic == "/tf_static";
        if !is_frame_topic && !aux {
            return Ok(ControlFlow::Continue(()));
        }
        let Some(enc) = m.encoding else {
            return Err(BagError::MessageEncoding {
                topic: m.topic.to_string(),
                encoding: m.encoding_name.to_string(),
            });
        };
        if m.topic == info_topic && m.type_name == "sensor_msgs/CameraInfo" {
            info = Some(CameraInfo::decode(m.data, enc).map_err(decode_err)?.1);
        } else if m.topic == opts.joint_states_topic && m.type_name == "sensor_msgs/JointState" {
            joints = Some(JointState::decode(m.data, enc).map_err(decode_err)?.1);
        } else if (m.topic == "/tf" || m.topic == "/tf_static")
            && m.type_name == "tf2_msgs/TFMessage"
        {
            for t in decode_tf(m.data, enc).map_err(decode_err)? {
                tf.insert(t);
            }
        }
        if !is_frame_topic {
            return Ok(ControlFlow::Continue(()));
        }
        let this = index;
        index += 1;
        let rel_s = stamp_s(m.log_time_ns - t0.min(m.log_time_ns));
        if opts.from_s.is_some_and(|s| rel_s < s) || !this.is_multiple_of(opts.every) {
            return Ok(ControlFlow::Continue(()));
        }
        if opts.to_s.is_some_and(|s| rel_s > s) {
            return Ok(ControlFlow::Break(()));
        }
        let frame_err = |message: String| BagError::Frame {
            topic: m.topic.to_string(),
            index: this,
            message,
        };
        let k = opts
            .intrinsics
            .map(Ok)
            .or_else(|| info.as_ref().map(|i| i.intrinsics()));
        let decoded = match m.type_name {
            "sensor_msgs/PointCloud2" => PointCloud2::decode(m.data, enc)
                .map_err(decode_err)
                .and_then(|(h, pc)| {
                    // A cloud carries its points: CameraInfo's K only helps, and an
                    // uncalibrated camera's (zeros) is left out, the intrinsics then fitted.
                    let k = k.and_then(Result::ok);
                    let cloud = pc.to_cloud(k, opts.max_points).map_err(decode_err)?;
                    Ok((h, cloud))
                }),
            "sensor_msgs/Image" => {
                Image::decode(m.data, enc)
                    .map_err(decode_err)
                    .and_then(|(h, img)| {
                        let k = k.ok_or_else(|| {
                        frame_err(format!(
                            "a depth image needs intrinsics: no {info_topic} recorded before it \
                             (give --camera-info-topic or --intrinsics)"
                        ))
                    })?;
                        let k = k.map_err(decode_err)?;
                        let cloud = img.to_cloud(k, opts.max_points).map_err(decode_err)?;
                        Ok((h, cloud))
                    })
            }
            other => {
                return Err(BagError::Type {
                    topic: m.topic.to_string(),
                    type_name: other.to_string(),
                });
            }
        };
        let frame = decoded.map(|(header, cloud)| Frame {
            index: this,
            log_time_ns: m.log_time_ns,
            base_from_camera: tf.lookup(&opts.base_frame, &header.frame_id),
            header,
            cloud,
            joint_state: joints.clone(),
        });
        Ok(f(frame))
    })?;
    if index == 0 {
        return Err(BagError::NoTopic {
            topic: opts.topic.clone(),
            available: if topics.is_empty() {
                "none".into()
            } else {
                topics.join(", ")
            },
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tf(parent: &str, child: &str, t: [f64; 3], q: [f64; 4]) -> Transform {
        Transform {
            stamp_ns: 0,
            parent: parent.into(),
            child: child.into(),
            translation_m: t,
            rotation_xyzw: q,
        }
    }

    #[test]
    fn a_chain_of_transforms_gives_the_camera_in_the_base_frame() {
        let mut tree = TfTree::default();
        let s = std::f64::consts::FRAC_1_SQRT_2;
        // base -> head (up 0.5, turned 90 deg about z) -> camera (0.1 along head x).
        tree.insert(tf("base", "head", [0.0, 0.0, 0.5], [0.0, 0.0, s, s]));
        tree.insert(tf("/head", "camera", [0.1, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]));
        tree.insert(tf("world", "table", [1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]));
        let p = tree.lookup("base", "camera").unwrap() * nalgebra::Point3::origin();
        assert!((p - nalgebra::Point3::new(0.0, 0.1, 0.5)).norm() < 1e-12);
        let back = tree.lookup("camera", "base").unwrap() * p;
        assert!(back.coords.norm() < 1e-12);
        assert!(tree.lookup("base", "table").is_none());
    }

    #[test]
    fn a_file_of_neither_type_is_named() {
        let e = for_each_message(Path::new("x.pcd"), |_| Ok(ControlFlow::Continue(())));
        assert!(matches!(e, Err(BagError::UnknownType { .. })));
        let dir = std::env::temp_dir().join(format!("holeplan-bag-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for name in ["junk.bag", "junk.mcap"] {
            let p = dir.join(name);
            std::fs::write(&p, b"#ROSBAG V2.0\nnot a bag at all").unwrap();
            let e = for_each_message(&p, |_| Ok(ControlFlow::Continue(()))).unwrap_err();
            assert!(
                matches!(e, BagError::Format { .. } | BagError::Open { .. }),
                "{name}: {e}"
            );
        }
        std::fs::remove_dir_all(&dir).ok();
    }
}

//! Errors of the perception half: reading clouds and detecting planes, clusters and holes.
//! Every variant names what was wrong so a user can fix the input; none hides a panic.

/// A problem with a point cloud or the file it came from.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CloudError {
    #[error("cannot read {path}: {message}")]
    Io { path: String, message: String },
    #[error(
        "unknown cloud file type for {0:?}: expected .pcd, .ply, .png (16-bit depth), .pc2 (a ROS 1 serialized sensor_msgs/PointCloud2) or .rosimg (a ROS 1 serialized depth sensor_msgs/Image)"
    )]
    UnknownFileType(String),
    #[error("PCD header: {0}")]
    PcdHeader(String),
    #[error("PCD DATA kind {0:?} is not one of ascii, binary, binary_compressed")]
    PcdUnknownData(String),
    #[error("PLY header: {0}")]
    PlyHeader(String),
    #[error("the cloud has no {0} field")]
    MissingField(&'static str),
    #[error("file body is truncated: header needs {needed} bytes, body holds {available}")]
    Truncated { needed: usize, available: usize },
    #[error("header claims {claimed} points but the body holds {found}")]
    CountMismatch { claimed: usize, found: usize },
    #[error("LZF data is corrupt: {0}")]
    Lzf(String),
    #[error("bad value in body: {0}")]
    BadValue(String),
    #[error("depth PNG: {0}")]
    DepthPng(String),
    #[error("the cloud is empty")]
    Empty,
    #[error("the cloud has {points} points, over the limit of {limit}")]
    TooManyPoints { points: usize, limit: usize },
    #[error(
        "the unorganized cloud of {points} points spans a {width} x {height} pixel grid through its intrinsics, over the limit of {limit} pixels (wrong intrinsics, or points far off the camera axis?)"
    )]
    GridTooLarge {
        points: usize,
        width: u64,
        height: u64,
        limit: usize,
    },
    #[error(
        "the compressed body decodes to {needed} bytes before its x y z end, over the budget of {budget}"
    )]
    DecodeBudget { needed: usize, budget: usize },
    #[error("width {width} x height {height} does not match {points} points")]
    SizeMismatch {
        width: usize,
        height: usize,
        points: usize,
    },
    #[error("every point is NaN: the cloud holds no measurement")]
    AllNan,
    #[error("point {index} has an infinite coordinate")]
    InfiniteValue { index: usize },
    #[error("no finite point lies in front of the camera (z > 0)")]
    NothingInFront,
    #[error("bad intrinsics: {0}")]
    BadIntrinsics(String),
    #[error("ROS message: {0}")]
    Ros(#[from] crate::perception::io::ros::RosError),
}

/// A reason detection could not produce a scene at all (as opposed to finding no hole).
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum DetectError {
    #[error(transparent)]
    Cloud(#[from] CloudError),
    #[error("no table plane found: {0}")]
    NoPlane(crate::perception::plane::NoPlane),
    #[error("bad option {name}: {message}")]
    BadOption { name: &'static str, message: String },
}

//! Cloud file readers and writers: PCD, PLY, 16-bit depth PNG and ROS 1 serialized
//! PointCloud2 / depth Image messages, chosen by file extension.

pub mod bag;
pub mod depth_png;
pub mod lzf;
pub mod pcd;
pub mod ply;
pub mod ros;
pub mod wire;

use std::path::Path;

use crate::perception::cloud::{Intrinsics, PointCloud};
use crate::perception::error::CloudError;

/// Reads a cloud file by extension (`.pcd`, `.ply`, `.png`, `.pc2`, `.rosimg`). A depth image
/// (PNG or ROS Image) needs `intrinsics`; for the others they are attached when given.
///
/// # Errors
/// I/O failures and every format error of the readers, naming the file.
pub fn read_cloud(
    path: &Path,
    intrinsics: Option<Intrinsics>,
    max_points: usize,
) -> Result<PointCloud, CloudError> {
    let bytes = std::fs::read(path).map_err(|e| CloudError::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    })?;
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(|e| e.to_ascii_lowercase())
        .unwrap_or_default();
    let mut cloud = match ext.as_str() {
        "pcd" => pcd::parse_pcd(&bytes, max_points)?,
        "ply" => ply::parse_ply_cloud(&bytes, max_points)?,
        "png" => {
            let k = intrinsics.ok_or_else(|| {
                CloudError::BadIntrinsics("a depth PNG needs --intrinsics fx,fy,cx,cy".into())
            })?;
            depth_png::parse_depth_png(&bytes, k, max_points)?
        }
        "pc2" => ros::PointCloud2::from_ros1(&bytes)?.to_cloud(intrinsics, max_points)?,
        "rosimg" => {
            let k = intrinsics.ok_or_else(|| {
                CloudError::BadIntrinsics(
                    "a depth image needs --intrinsics fx,fy,cx,cy (CameraInfo's K)".into(),
                )
            })?;
            ros::Image::from_ros1(&bytes)?.to_cloud(k, max_points)?
        }
        _ => return Err(CloudError::UnknownFileType(path.display().to_string())),
    };
    if intrinsics.is_some() {
        cloud.intrinsics = intrinsics;
    }
    Ok(cloud)
}

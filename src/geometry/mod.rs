//! Shared geometric vocabulary: scalar and point aliases, rigid poses, and the frames used in
//! names throughout the crate.
//!
//! Frames:
//! - `camera`: the depth camera's optical frame, x right, y down, z forward (metres).
//! - `base`: the robot base frame (Baxter's `base` link), z up.
//! - `plane`: a table-plane frame, z along the plane normal (towards the camera), origin on the plane.
//!
//! A transform named `a_from_b` maps coordinates in frame `b` to frame `a`, so
//! `base_from_camera * p_in_camera` reads right to left. This module holds no algorithms.

pub mod polygon;

use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3};
use serde::Serialize;

/// The scalar used for all geometry that is not bulk point storage.
pub type Real = f64;
/// A point in some frame, metres.
pub type Point = Point3<Real>;
/// A free vector in some frame.
pub type Vec3 = Vector3<Real>;
/// A rigid transform.
pub type Iso3 = Isometry3<Real>;

/// Largest translation of a pose (camera or robot), metres: a robot cell, with room.
pub const MAX_TRANSLATION_M: Real = 100.0;

/// Errors in geometric inputs given by users (poses on the command line or over the wire).
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum PoseError {
    /// Wrong number of comma-separated numbers.
    #[error("pose needs 7 numbers x,y,z,qx,qy,qz,qw, got {0}")]
    WrongCount(usize),
    /// A number did not parse.
    #[error("pose value {index} ({text:?}) is not a number")]
    NotANumber { index: usize, text: String },
    /// A value was NaN or infinite.
    #[error("pose value {index} is not finite")]
    NotFinite { index: usize },
    /// A translation beyond [`MAX_TRANSLATION_M`].
    #[error("pose value {index} ({value:.4e} m) is beyond 100 m: not a camera or robot pose")]
    TooFar { index: usize, value: Real },
    /// The quaternion is far from unit length.
    #[error("pose quaternion has norm {norm:.6}, expected 1 (within 1e-3)")]
    NonUnitQuaternion { norm: Real },
}

/// Builds a pose from a translation (metres) and a quaternion (x, y, z, w) that must be unit
/// within 1e-3 (it is renormalised).
///
/// # Errors
/// Non-finite values or a quaternion whose norm differs from 1 by more than 1e-3.
pub fn pose_from_xyz_quat(t: [Real; 3], q_xyzw: [Real; 4]) -> Result<Iso3, PoseError> {
    for (index, v) in t.iter().chain(q_xyzw.iter()).enumerate() {
        if !v.is_finite() {
            return Err(PoseError::NotFinite { index });
        }
    }
    if let Some(index) = t.iter().position(|v| v.abs() > MAX_TRANSLATION_M) {
        return Err(PoseError::TooFar {
            index,
            value: t[index],
        });
    }
    let q = Quaternion::new(q_xyzw[3], q_xyzw[0], q_xyzw[1], q_xyzw[2]);
    let norm = q.norm();
    if (norm - 1.0).abs() > 1e-3 {
        return Err(PoseError::NonUnitQuaternion { norm });
    }
    Ok(Isometry3::from_parts(
        Translation3::new(t[0], t[1], t[2]),
        UnitQuaternion::from_quaternion(q),
    ))
}

/// Parses `x,y,z,qx,qy,qz,qw`.
///
/// # Errors
/// See [`PoseError`].
pub fn parse_pose(text: &str) -> Result<Iso3, PoseError> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    if parts.len() != 7 {
        return Err(PoseError::WrongCount(parts.len()));
    }
    let mut v = [0.0; 7];
    for (index, p) in parts.iter().enumerate() {
        v[index] = p.parse::<Real>().map_err(|_| PoseError::NotANumber {
            index,
            text: (*p).to_string(),
        })?;
    }
    pose_from_xyz_quat([v[0], v[1], v[2]], [v[3], v[4], v[5], v[6]])
}

/// A pose as it appears in JSON output: translation in metres and quaternion x, y, z, w.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct PoseJson {
    pub translation_m: [Real; 3],
    pub quaternion_xyzw: [Real; 4],
}

impl From<&Iso3> for PoseJson {
    fn from(p: &Iso3) -> Self {
        let q = p.rotation.quaternion();
        PoseJson {
            translation_m: [p.translation.x, p.translation.y, p.translation.z],
            quaternion_xyzw: [q.i, q.j, q.k, q.w],
        }
    }
}

/// Angle between two vectors in radians (0 for a zero vector).
pub fn angle_between(a: &Vec3, b: &Vec3) -> Real {
    let na = a.norm();
    let nb = b.norm();
    if na == 0.0 || nb == 0.0 {
        return 0.0;
    }
    (a.dot(b) / (na * nb)).clamp(-1.0, 1.0).acos()
}

/// Any unit vector perpendicular to `n` (which must be non-zero).
pub fn any_perpendicular(n: &Vec3) -> Vec3 {
    let helper = if n.x.abs() < 0.9 {
        Vec3::x()
    } else {
        Vec3::y()
    };
    n.cross(&helper).normalize()
}

/// The mean of `pts` (the origin when there are none).
pub fn centroid(pts: &[Point]) -> Point {
    Point::from(pts.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / pts.len().max(1) as Real)
}

/// The centroid of `pts`, and the eigenvalues and unit eigenvectors of their scatter matrix by
/// ascending spread (the first axis is the least-squares plane normal). `None` for fewer than
/// three points.
pub fn principal_axes(pts: &[Point]) -> Option<(Point, [Real; 3], [Vec3; 3])> {
    if pts.len() < 3 {
        return None;
    }
    let c = centroid(pts);
    let mut cov = nalgebra::Matrix3::zeros();
    for p in pts {
        let d = p - c;
        cov += d * d.transpose();
    }
    let (vals, axes) = sym_eigen_ascending(&cov);
    Some((c, vals, axes))
}

/// Converts an array point to a [`Point`].
pub fn p3(a: [f32; 3]) -> Point {
    Point::new(a[0] as Real, a[1] as Real, a[2] as Real)
}

/// Symmetric 3x3 eigen decomposition, eigenvalues ascending with matching unit eigenvectors.
pub fn sym_eigen_ascending(m: &nalgebra::Matrix3<Real>) -> ([Real; 3], [Vec3; 3]) {
    let e = nalgebra::SymmetricEigen::new(*m);
    let mut idx = [0usize, 1, 2];
    idx.sort_by(|&a, &b| e.eigenvalues[a].total_cmp(&e.eigenvalues[b]));
    let vals = [
        e.eigenvalues[idx[0]],
        e.eigenvalues[idx[1]],
        e.eigenvalues[idx[2]],
    ];
    let vecs = [
        e.eigenvectors.column(idx[0]).into_owned(),
        e.eigenvectors.column(idx[1]).into_owned(),
        e.eigenvectors.column(idx[2]).into_owned(),
    ];
    (vals, vecs)
}

/// The camera pose of the default Baxter set-up: camera at (0.043, 0, 0.557) in `base`,
/// looking forward and 45 degrees down, camera x axis = base -y.
pub fn default_base_from_camera() -> Iso3 {
    // Unit by construction (the quaternion of the default set-up).
    pose_from_xyz_quat(
        [0.043, 0.0, 0.557],
        [-0.653281, 0.653281, -0.270598, 0.270598],
    )
    .expect("the default camera pose is a valid unit quaternion")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_camera_looks_forward_and_down() {
        let b = default_base_from_camera();
        let z_cam = b.rotation * Vec3::z();
        let x_cam = b.rotation * Vec3::x();
        assert!((x_cam - (-Vec3::y())).norm() < 1e-5, "{x_cam}");
        let down = angle_between(&z_cam, &Vec3::new(1.0, 0.0, -1.0));
        assert!(down < 1e-4, "{z_cam}");
    }

    #[test]
    fn pose_parse_errors_are_named() {
        assert_eq!(parse_pose("1,2"), Err(PoseError::WrongCount(2)));
        assert!(matches!(
            parse_pose("0,0,0,0,0,0,2"),
            Err(PoseError::NonUnitQuaternion { .. })
        ));
        assert!(matches!(
            parse_pose("0,0,x,0,0,0,1"),
            Err(PoseError::NotANumber { index: 2, .. })
        ));
        assert!(matches!(
            parse_pose("0,0,NaN,0,0,0,1"),
            Err(PoseError::NotFinite { index: 2 })
        ));
    }
}

//! The trajectory a plan hands to the robot: ROS `trajectory_msgs/JointTrajectory` field for
//! field. Its own module so that the time parameterisation that makes it and the checker that
//! reads it depend on it, not on each other.

use serde::Serialize;

use crate::geometry::Real;

/// ROS `builtin_interfaces/Duration` (ROS 1: `secs`, `nsecs`).
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct RosDuration {
    pub secs: i32,
    pub nsecs: i32,
}

impl RosDuration {
    pub fn from_secs(t: Real) -> Self {
        let secs = t.floor();
        let mut nsecs = ((t - secs) * 1e9).round();
        let mut secs = secs as i32;
        if nsecs >= 1e9 {
            secs += 1;
            nsecs -= 1e9;
        }
        RosDuration {
            secs,
            nsecs: nsecs as i32,
        }
    }
}

/// One point of `trajectory_msgs/JointTrajectoryPoint`.
#[derive(Debug, Clone, Serialize)]
pub struct TrajectoryPoint {
    pub positions: Vec<Real>,
    pub velocities: Vec<Real>,
    pub accelerations: Vec<Real>,
    /// Empty: Baxter's joint trajectory action server ignores it.
    pub effort: Vec<Real>,
    pub time_from_start: RosDuration,
    /// The same time as seconds (not a ROS field; for plotting and checks).
    pub time_from_start_s: Real,
}

/// `std_msgs/Header` as far as a plan fills it.
#[derive(Debug, Clone, Serialize)]
pub struct Header {
    pub frame_id: String,
}

/// `trajectory_msgs/JointTrajectory`.
#[derive(Debug, Clone, Serialize)]
pub struct JointTrajectory {
    pub header: Header,
    pub joint_names: Vec<String>,
    pub points: Vec<TrajectoryPoint>,
}

//! Insertion planning: from a hole estimate and the robot's state to a checked Baxter joint
//! trajectory (paper section 3.2.3): approach by RRT-Connect, straight Cartesian insertion,
//! hooking lift, time parameterisation, and the checker every result passes.
//!
//! - `rrt`: RRT-Connect and shortcut smoothing in a joint box.
//! - `arm_problem`: the 7-D benchmark problem shared with OMPL's RRTConnect.

pub mod arm_problem;
pub mod rrt;

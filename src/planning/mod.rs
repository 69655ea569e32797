//! Insertion planning: from a hole estimate and the robot's state to a checked Baxter joint
//! trajectory (paper section 3.2.3): approach by RRT-Connect, straight Cartesian insertion,
//! hooking lift, time parameterisation, and the checker every result passes.
//!
//! - `rrt`: RRT-Connect and shortcut smoothing in a joint box.
//! - `arm_problem`: the 7-D benchmark problem shared with OMPL's RRTConnect.
//! - `state`: the robot state as Baxter publishes it, to joint vectors.
//! - `trajectory`: the ROS `JointTrajectory` a plan hands over.
//! - `timing`: time parameterisation of joint paths into that trajectory.
//! - `check`: the checker every plan passes.
//! - `cone`: the admissible insertion directions through a hole's rim.
//! - `cage`: closing the gripper round the rim after a one-finger insertion, and its certificate.
//! - `plan`: goal frames, roll, approach, insertion, lift: the whole plan.

pub mod arm_problem;
pub mod cage;
pub mod check;
pub mod cone;
pub mod plan;
pub mod rrt;
pub mod state;
pub mod timing;
pub mod trajectory;

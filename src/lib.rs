//! holeplan: through-hole detection in one depth-camera point cloud, and the first motion of a
//! hooking grasp (a Baxter finger inserted through the hole), after Makihara, Otsubo and
//! Makita, J. Robotics and Mechatronics, 2023.
//!
//! # Layout
//! - [`fuzzing`]: the entry points of the fuzz targets and their regression replay.
//! - [`geometry`]: aliases, poses and frame conventions shared by everything.
//! - [`perception`]: cloud readers, table plane, clusters, planar mesh, holes, the detection
//!   pipeline and its SVG picture.
//! - [`robot`]: the URDF robot model (Baxter embedded), kinematics, inverse kinematics.
//! - [`planning`]: approach, insertion and lift of one finger through a hole; checked trajectories.
//! - [`pipeline`]: detection turned into planning goals and obstacles; detect-then-plan.
//! - [`synth`]: synthetic scenes with ground truth (a ray-cast Kinect v1 model).
//! - [`eval`]: the accuracy benchmark over synthetic scenes and the real scans.
//! - [`eval_insertion`]: the insertion benchmark in simulation, judged on the ground truth.
//! - [`bench`]: repeated-run timing of the pipeline stages.
//! - [`demo`]: the built-in scene the `holeplan demo` command runs.
//! - `xml`: XML text escaping for the URDF re-serialiser and the SVG picture.

pub mod bench;
pub mod demo;
pub mod eval;
pub mod eval_insertion;
pub mod fuzzing;
pub mod geometry;
pub mod perception;
pub mod pipeline;
pub mod planning;
pub mod robot;
pub mod service;
pub mod synth;
mod xml;

pub use perception::cloud::{Intrinsics, PointCloud};
pub use perception::detect::{DetectOptions, Detection, Viewpoint, detect};

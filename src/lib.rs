//! holeplan: through-hole detection in one depth-camera point cloud, and the first motion of a
//! hooking grasp (a Baxter finger inserted through the hole), after Makihara, Otsubo and
//! Makita, J. Robotics and Mechatronics, 2023.
//!
//! # Layout
//! The library:
//! - `geometry`: aliases, poses and frame conventions shared by everything.
//! - `perception`: cloud readers, table plane, clusters, planar mesh, holes, the detection
//!   pipeline and its SVG picture.
//! - `robot`: the URDF robot model (Baxter embedded), kinematics, inverse kinematics.
//! - `planning`: approach, insertion and lift of one finger through a hole; checked trajectories.
//! - `pipeline`: detection turned into planning goals and obstacles; detect-then-plan.
//! - `service`: the gRPC and REST server.
//!
//! The harnesses, behind the `harness` feature (on by default; the `holeplan` binary needs it):
//! - `synth`: synthetic scenes with ground truth (a ray-cast Kinect v1 model).
//! - `eval`: the accuracy benchmark over synthetic scenes and the real scans.
//! - `eval_insertion`: the insertion benchmark in simulation, judged on the ground truth.
//! - `physics`: a planned insertion replayed in a rigid-body simulator (is the object hooked).
//! - `bench`: repeated-run timing of the pipeline stages (and `service::load`, the load
//!   generator).
//! - `demo`: the built-in scene the `holeplan demo` command runs.
//! - `fuzzing`: the entry points of the fuzz targets and their regression replay.
//!
//! - `xml`: XML text escaping for the URDF re-serialiser and the SVG picture.

#[cfg(feature = "harness")]
pub mod bench;
#[cfg(feature = "harness")]
pub mod demo;
#[cfg(feature = "harness")]
pub mod eval;
#[cfg(feature = "harness")]
pub mod eval_insertion;
#[cfg(feature = "harness")]
pub mod fuzzing;
pub mod geometry;
pub mod perception;
#[cfg(feature = "harness")]
pub mod physics;
pub mod pipeline;
pub mod planning;
pub mod robot;
pub mod service;
#[cfg(feature = "harness")]
pub mod synth;
mod xml;

pub use perception::cloud::{Intrinsics, PointCloud};
pub use perception::detect::{DetectOptions, Detection, Viewpoint, detect};

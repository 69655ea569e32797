//! The robot: a URDF model (Baxter embedded), kinematics and inverse kinematics.
//!
//! - `model`: the read-only model: links, joints, limits, collision shapes, chains.
//! - `urdf`: every URDF-to-model conversion, the embedded Baxter, mesh resolution.
//! - `fk`: forward kinematics and the geometric Jacobian of a chain.
//! - `gripper`: finger geometry, passable cross-section, the insertion tool frame.
//! - `ik`: inverse kinematics for a 6-D pose (damped least squares with restarts).
//! - `collision`: collision shapes, allowed-collision matrix, environment queries (parry).
//! - `cache`: models parsed once, shared by id (SHA-256 of the URDF text).
//! - `error`: the errors of this module.

pub mod cache;
pub mod collision;
pub mod error;
pub mod fk;
pub mod gripper;
pub mod ik;
pub mod model;
pub mod urdf;

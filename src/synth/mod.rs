//! Synthetic scenes with ground truth: triangle meshes of rings, mugs, clutter and real scanned
//! meshes, a BVH ray caster, and a Kinect v1 sensor model that turns a scene into the
//! organized cloud the perception stage consumes.
//!
//! - `mesh`: mesh generators and loading.
//! - `bvh`: ray casting.
//! - `kinect`: the sensor model.
//! - `scene`: seeded scene generation and ground truth.
//! - `simplify`: mesh simplification within a stated error (for the physics check).

pub mod bvh;
pub mod kinect;
pub mod mesh;
pub mod scene;
pub mod simplify;

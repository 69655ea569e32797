//! Perception: from one point cloud to the table plane, the objects on it and their
//! through-holes (paper sections 3.1 and 3.2.1-3.2.2).
//!
//! - `cloud`: the point cloud type and its validation.
//! - `io`: PCD, PLY and depth-PNG readers and writers.
//! - `plane`: RANSAC table plane.
//! - `cluster`: objects above the table, Euclidean clusters on the grid.
//! - `support`: raised support surfaces (a box top) that objects stand on.
//! - `gaps`: joining loose ends: grouping clusters and bridging gaps of missing depth.
//! - `mesh2d`: the perspective-projected planar mesh of a cluster and its boundary loops.
//! - `grid`: a read-only view of the cloud with the bridge pixels over it.
//! - `raster`: the union-find the grid stages share, and their two-thread split.
//! - `holes`: hole candidates, the seen-through test, reaching points, normal and size.
//! - `detect`: the pipeline over all of the above.
//! - `svg`: a picture of what was found.
//! - `error`: the errors of this module.

pub mod cloud;
pub mod cluster;
pub mod detect;
pub mod error;
pub mod gaps;
pub mod grid;
pub mod holes;
pub mod io;
pub mod mesh2d;
pub mod plane;
pub mod raster;
pub mod support;
pub mod svg;

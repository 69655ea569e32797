//! The planning service: gRPC (tonic) and a small REST endpoint (axum) over a fixed worker
//! pool.

/// Generated from `proto/holeplan/v1/holeplan.proto`.
pub mod proto {
    #![allow(clippy::all, missing_docs)]
    tonic::include_proto!("holeplan.v1");
    /// The file descriptor set, for server reflection.
    pub const FILE_DESCRIPTOR_SET: &[u8] =
        include_bytes!(concat!(env!("OUT_DIR"), "/holeplan_descriptor.bin"));
}

//! The `eeac.v1` gRPC protocol: the generated prost/tonic types, and the
//! conversions between wire messages and the domain types of `eeac-common`.
//! This is the only crate that knows prost and tonic message types.

#[allow(missing_docs, clippy::all)]
pub mod v1 {
    //! Generated from `proto/eeac/v1/learner.proto`.
    tonic::include_proto!("eeac.v1");
}

pub mod convert;

pub use convert::WireError;

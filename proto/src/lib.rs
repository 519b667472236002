//! The `eeac.v1` gRPC protocol: the `.proto` files, the generated prost/tonic
//! types, and the conversions between wire messages and the domain types of
//! `eeac-common`.
//!
//! Nothing is here yet: the learner service and its messages arrive with the
//! distributed-training work. This crate exists so that the dependency
//! direction (`proto` → `common`, never the reverse) is fixed from the start.

//! The actor: steps a batch of local simulators with the current policy and
//! streams trajectory chunks to the learner.
//!
//! Nothing is here yet: actors arrive with the distributed-training work.
//! Actor and learner meet only through `eeac-proto` and `eeac-common`; this
//! crate never depends on `eeac-learner`.

//! The actor: steps a batch of local simulators with the current policy and
//! produces trajectory chunks for the learner.
//!
//! Actor and learner meet only through `eeac-proto` and `eeac-common`; this
//! crate never depends on `eeac-learner`.

pub mod board;
pub mod remote;
pub mod rollout;

pub use board::SnapshotBoard;
pub use rollout::RolloutWorker;

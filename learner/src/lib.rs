//! The learner: runs PPO on the trajectories the actors send, publishes each
//! new parameter version, and writes checkpoints.
//!
//! Nothing is here yet: the PPO learner arrives with the learning work.
//! Actor and learner meet only through `eeac-proto` and `eeac-common`; this
//! crate never depends on `eeac-actor`.

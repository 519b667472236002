//! The learner: runs PPO on the trajectories the actors send, publishes each
//! new parameter version, and writes checkpoints.
//!
//! Actor and learner meet only through `eeac-proto` and `eeac-common`; this
//! crate never depends on `eeac-actor`.

pub mod driver;
pub mod error;
pub mod gae;
pub mod metrics;
pub mod ppo;
pub mod run_files;
#[cfg(test)]
mod scratch;
pub mod service;
pub mod store;
pub mod tensorboard;
pub mod tls;

pub use error::{LearnerError, Result};
pub use ppo::{Learner, UpdateStats};

//! The one error type of `eeac-learner`.

use std::path::PathBuf;

/// What can go wrong in the learner.
#[derive(Debug, thiserror::Error)]
pub enum LearnerError {
    /// A chunk or checkpoint failed validation in the pure core.
    #[error(transparent)]
    Common(#[from] eeac_common::Error),
    /// The update produced a non-finite loss or gradient; the parameters
    /// were left as they were before the minibatch.
    #[error("the update diverged at minibatch {minibatch} of epoch {epoch}: {what} is not finite")]
    Diverged {
        /// Epoch of the update.
        epoch: usize,
        /// Minibatch within the epoch.
        minibatch: usize,
        /// What was non-finite.
        what: &'static str,
    },
    /// A chunk does not fit the run (wrong step count, version from the
    /// future, ...).
    #[error("chunk from actor {actor}: {reason}")]
    BadChunk {
        /// Actor that sent it.
        actor: u32,
        /// Why it cannot be used.
        reason: String,
    },
    /// The TLS material is unusable (not PEM, key and certificate that do
    /// not match, ...).
    #[error("TLS: {0}")]
    Tls(String),
    /// A file of the run failed `run.max_write_failures` write attempts in
    /// a row (see [`crate::run_files`]).
    #[error(
        "writes of {what} failed {failures} times in a row (run.max_write_failures = {failures}); the last: {last}"
    )]
    TooManyWriteFailures {
        /// Which file.
        what: &'static str,
        /// Failed attempts in a row.
        failures: u32,
        /// The last attempt's error.
        last: String,
    },
    /// A filesystem operation on the run directory failed. The OS error is
    /// part of the message and deliberately not a `source`, so a printed
    /// error chain names it once.
    #[error("{action} {path}: {error}")]
    Io {
        /// What was being done.
        action: &'static str,
        /// The path involved.
        path: PathBuf,
        /// The OS error.
        error: std::io::Error,
    },
}

impl LearnerError {
    /// A `map_err` adapter turning an `std::io::Error` from `action` on
    /// `path` into [`LearnerError::Io`].
    pub fn io(action: &'static str, path: &std::path::Path) -> impl FnOnce(std::io::Error) -> LearnerError {
        let path = path.to_path_buf();
        move |error| LearnerError::Io { action, path, error }
    }
}

/// Result alias of `eeac-learner`.
pub type Result<T, E = LearnerError> = std::result::Result<T, E>;

//! The one error type of `eeac-common`.

/// Everything that can go wrong inside the pure core: bad configuration and
/// bad input to the environment. Each variant names what was wrong precisely
/// enough for a user to fix it without reading code.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The configuration text is not valid TOML, or has an unknown key or a
    /// value of the wrong type. The message comes from the TOML parser and
    /// names the key, line and column.
    #[error("configuration could not be parsed: {0}")]
    ConfigParse(String),
    /// A configuration value parsed but is not allowed.
    #[error("configuration key `{key}`: {reason}")]
    ConfigInvalid {
        /// Dotted path of the offending key, e.g. `sim.airframe.mass_kg`.
        key: String,
        /// What is wrong with the value, including the value itself.
        reason: String,
    },
    /// A preset name that is not shipped.
    #[error("unknown {kind} preset `{name}` (known: {known})")]
    UnknownPreset {
        /// What kind of preset was asked for (`airframe`, `gyro`, `pid`).
        kind: &'static str,
        /// The name that was asked for.
        name: String,
        /// The names that exist, comma separated.
        known: String,
    },
    /// An action slice of the wrong length was handed to a vectorised env.
    #[error("expected {expected} action values ({envs} envs x 4 motors), got {got}")]
    ActionShape {
        /// Number of environments in the batch.
        envs: usize,
        /// Required length, `envs * 4`.
        expected: usize,
        /// Length that was passed.
        got: usize,
    },
    /// An action value that is NaN or infinite. The environment rejects the
    /// whole batch and its state is left unchanged.
    #[error("action of env {env}, motor {motor} is not finite ({value})")]
    NonFiniteAction {
        /// Index of the environment in the batch.
        env: usize,
        /// 0-based motor index (paper numbering minus one).
        motor: usize,
        /// The offending value.
        value: f32,
    },
    /// A trajectory chunk with a wrong shape or a non-finite value.
    #[error("invalid trajectory chunk: {what}: {detail}")]
    InvalidChunk {
        /// Which field is wrong.
        what: String,
        /// What is wrong with it.
        detail: String,
    },
    /// A checkpoint that cannot be used: corrupt, truncated, of another
    /// format, or missing a tensor.
    #[error("invalid checkpoint: {0}")]
    InvalidCheckpoint(String),
    /// A controller that reads observations of another width than the
    /// environment writes (a checkpoint evaluated with another `[obs]`).
    #[error("the controller reads observations of {controller} values, the environment writes {env}")]
    ObservationWidth {
        /// Values the controller reads.
        controller: usize,
        /// Values the environment writes.
        env: usize,
    },
    /// A seed slice whose length does not match the number of environments.
    #[error("expected {expected} seeds, got {got}")]
    SeedCount {
        /// Number of environments.
        expected: usize,
        /// Number of seeds passed.
        got: usize,
    },
}

/// Result alias of `eeac-common`.
pub type Result<T, E = Error> = std::result::Result<T, E>;

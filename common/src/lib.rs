//! The pure, synchronous core of eeac.
//!
//! Everything that decides *what* is simulated and measured lives here:
//! configuration types, the quadcopter rotational model, the attitude-rate
//! task with its rewards and noise, the PID baseline and the metrics. The
//! crate does no IO, reads no clock and owns no ambient randomness: every
//! random draw comes from an explicitly seeded generator, so the same
//! configuration, seed and actions give the same numbers bit for bit.
//!
//! Conventions (docs/reference/simulator.md §1): body frame FRD (x forward, y right, z down);
//! motors numbered as in the paper, 1 front-left, 2 front-right, 3 rear-right,
//! 4 rear-left (0-based in arrays); SI units everywhere, RPM only in reports.

pub mod agent;
pub mod airframe;
pub mod checkpoint;
pub mod config;
pub mod dynamics;
pub mod env;
pub mod error;
pub mod eval;
pub mod metrics;
pub mod nn;
pub mod noise;
pub mod obs_norm;
pub mod observation;
pub mod pid;
pub mod reward;
pub mod rollout;
pub mod seed;
pub mod task;
pub mod train;
pub mod units;
pub mod validate;

pub use config::Config;
pub use error::{Error, Result};

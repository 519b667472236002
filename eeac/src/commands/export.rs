//! `eeac export`'s flags: a trained policy as an ONNX model or a C99 header
//! and source. The command itself is [`crate::export::run`], which imports
//! these flags from here, and `main` dispatches to it directly.

use std::path::PathBuf;

use clap::{Args, ValueEnum};

pub use crate::options::ControllerKind;

/// What `eeac export` writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum ExportFormat {
    /// An ONNX model (opset 13): input `obs` [N, obs_dim], output `duty`
    /// [N, 4] (and a recurrent policy's state `h_in`, `h_out` [N, H]; a
    /// residual policy's target rate `target` [N, 3] and its PID's state
    /// `pid_in`, `pid_out` [N, 7]).
    Onnx,
    /// A C99 header and source: `eeac_policy(obs, duty)` (a recurrent
    /// policy's `eeac_policy(obs, h_in, duty, h_out)`; a residual policy's
    /// also takes `target`, `pid_in` and `pid_out`), weights as constants.
    C,
}

/// `eeac export` flags.
#[derive(Debug, Args)]
pub struct ExportArgs {
    /// The policy: a checkpoint file, or `latest` (the newest valid
    /// checkpoint of `--run`).
    #[arg(long)]
    pub controller: ControllerKind,
    /// Run directory for `--controller latest`.
    #[arg(long, value_name = "DIR")]
    pub run: Option<PathBuf>,
    /// Output format.
    #[arg(long, value_enum)]
    pub format: ExportFormat,
    /// Output file: the `.onnx` model, or for C the `.c` source (the header
    /// is written beside it with the same name and `.h`).
    #[arg(short = 'o', long = "out", value_name = "FILE")]
    pub out: PathBuf,
}

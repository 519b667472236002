//! `eeac report`: evaluate the checkpoints of runs and sweeps against the
//! PID, draw the paper's figures and rank everything ([`crate::report`]
//! does the work).

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

use crate::options::{ConfigArgs, Switch};

/// `eeac report` flags.
#[derive(Debug, Args)]
pub struct ReportArgs {
    /// Evaluation configuration (default: the first run's `config.toml`).
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Run directory, or an `eeac sweep` output directory (one entry per
    /// point, averaged over its seeds); repeat for several.
    #[arg(long, value_name = "DIR", required = true)]
    pub run: Vec<PathBuf>,
    /// Output directory for figures, CSV and summary.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Episodes per checkpoint.
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u32).range(1..=10_000))]
    pub episodes: u32,
    /// Evaluation seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Actuator noise in the evaluation environment.
    #[arg(long, value_enum)]
    pub actuator_noise: Option<Switch>,
    /// Evaluate every N-th checkpoint (the last one always).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
    pub every: u64,
}

/// Runs `eeac report`.
pub fn exec(args: ReportArgs) -> Result<()> {
    crate::report::write(&crate::report::Request {
        config: args.config.load_given()?,
        runs: args.run,
        out: args.out,
        episodes: args.episodes as usize,
        seed: args.seed,
        actuator_noise: args.actuator_noise.map(Switch::is_on),
        every: args.every,
    })
}

//! `eeac bench`: measure the throughput of the simulator, the networks, the
//! learner and end-to-end training ([`crate::bench`] lists the benchmarks).

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

/// `eeac bench` flags.
#[derive(Debug, Args)]
pub struct BenchArgs {
    /// Timed rounds per benchmark (the median is reported).
    #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u32).range(1..=1000))]
    pub rounds: u32,
    /// Steps of each end-to-end training round.
    #[arg(long, default_value_t = 300_000)]
    pub train_steps: u64,
    /// Run only the benchmarks whose name contains this (repeatable), e.g.
    /// `--only shm/ --only train/`.
    #[arg(long, value_name = "TEXT")]
    pub only: Vec<String>,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Draw the benchmarks measured in turns (`train/`, `follow/`, `status/`), every
    /// round, to this PNG (and SVG) file.
    #[arg(long, value_name = "FILE.png")]
    pub figure: Option<PathBuf>,
}

/// Runs `eeac bench`.
pub fn exec(args: BenchArgs) -> Result<()> {
    crate::bench::run(&crate::bench::Options {
        rounds: args.rounds,
        train_steps: args.train_steps,
        only: args.only,
        json: args.json,
        figure: args.figure,
    })
}

//! `eeac sweep`: train every point of a hyperparameter grid with several
//! seeds, evaluate each run beside the PID, and tabulate and plot the
//! results ([`crate::sweep`] does the work and documents the files).

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;

use crate::sweep::{self, Select};

/// `eeac sweep` flags.
#[derive(Debug, Args)]
pub struct SweepArgs {
    /// Grid file (TOML: `base`, `steps`, `[set]`, `[axes]`, `[[point]]`).
    #[arg(long, value_name = "FILE", required_unless_present = "collect")]
    pub grid: Option<PathBuf>,
    /// Seeds per point: runs with `run.seed` = 1..=N.
    #[arg(long, value_name = "N", required_unless_present = "collect",
          value_parser = clap::value_parser!(u64).range(1..=sweep::MAX_SEEDS))]
    pub seeds: Option<u64>,
    /// Output directory of the sweep (also where a sweep resumes from).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Runs trained or evaluated at once (default: the number of CPUs).
    #[arg(long, value_name = "N", value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..))]
    pub jobs: Option<usize>,
    /// Episodes per evaluation (and per validation of `--select best`).
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u32).range(1..=100_000))]
    pub episodes: u32,
    /// Which checkpoint of a run to evaluate.
    #[arg(long, value_enum, default_value = "final")]
    pub select: Select,
    /// Run only this point (all its seeds, or `--seed`) and append its rows,
    /// e.g. one point per cluster job; build the summary with `--collect`.
    #[arg(long, value_name = "INDEX")]
    pub point: Option<usize>,
    /// Run only this seed.
    #[arg(long, value_name = "S")]
    pub seed: Option<u64>,
    /// Train nothing: only rebuild `summary.md` and the figure from
    /// `results.csv`.
    #[arg(long, conflicts_with_all = ["point", "seed", "seeds", "jobs"])]
    pub collect: bool,
    /// Print failures only.
    #[arg(long)]
    pub quiet: bool,
}

/// Runs `eeac sweep`.
pub fn exec(args: SweepArgs) -> Result<()> {
    if args.collect {
        return sweep::collect(&args.out, args.grid.as_deref());
    }
    let grid = args.grid.context("--grid FILE is needed (unless --collect)")?;
    let seeds = args.seeds.context("--seeds N is needed (unless --collect)")?;
    let options = sweep::Options {
        jobs: args.jobs,
        episodes: args.episodes,
        select: args.select,
        point: args.point,
        seed: args.seed,
        quiet: args.quiet,
    };
    sweep::run(&grid, seeds, &args.out, &options)
}

//! Command-line flags, parsed by clap and validated into typed arguments.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand, ValueEnum};

/// Train and evaluate energy-efficient quadcopter attitude controllers.
#[derive(Debug, Parser)]
#[command(name = "eeac", version, about, long_about = None)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run a controller on a target suite and print the metrics.
    #[command(after_help = "Examples:\n  \
        eeac eval --controller pid --suite ep --episodes 100 --seed 1\n  \
        eeac eval --controller pid --suite step --trace step.csv --plot step.png\n  \
        eeac eval --controller pid --pid gymfc --json\n  \
        eeac eval --controller constant --duty 0.5")]
    Eval(EvalArgs),
    /// Retune the PID gains by coordinate search on the step suite.
    #[command(after_help = "Example:\n  eeac tune-pid --start gymfc --episodes 16 --seed 1")]
    TunePid(TuneArgs),
}

/// Which controller `eeac eval` runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum ControllerKind {
    /// The PID baseline with the configured (or `--pid`) gains.
    Pid,
    /// The same duty on every motor, always (the do-nothing reference).
    Constant,
}

/// Target suites.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum SuiteArg {
    /// One random target per 1 s episode.
    Ep,
    /// 5 s episodes whose targets change at 0.75 s and 3.75 s.
    Step,
}

/// On or off.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Switch {
    /// Enabled.
    On,
    /// Disabled.
    Off,
}

/// Flags shared by every command that builds a configuration.
#[derive(Debug, Args)]
pub struct ConfigArgs {
    /// TOML configuration file; keys left out take the defaults of
    /// configs/default.toml (which is embedded in the binary).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
}

/// `eeac eval` flags.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Configuration.
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Controller to run.
    #[arg(long, value_enum, default_value = "pid")]
    pub controller: ControllerKind,
    /// PID gain preset (`iris`, `gymfc`) overriding the configuration's.
    #[arg(long, value_name = "PRESET")]
    pub pid: Option<String>,
    /// Duty of the constant controller, in [0, 1].
    #[arg(long, default_value_t = 0.5)]
    pub duty: f32,
    /// Target suite (overrides `task.suite`).
    #[arg(long, value_enum, default_value = "ep")]
    pub suite: SuiteArg,
    /// Number of episodes.
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u32).range(1..=100_000))]
    pub episodes: u32,
    /// Evaluation seed: the same seed gives every controller the same targets
    /// and noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Actuator (OU) noise on or off (overrides `actuator_noise.enabled`).
    #[arg(long, value_enum)]
    pub actuator_noise: Option<Switch>,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Write the first episode's per-step trace to this CSV file.
    #[arg(long, value_name = "FILE.csv")]
    pub trace: Option<PathBuf>,
    /// Plot the first episode's rates against the targets to this PNG file
    /// (an SVG is written beside it).
    #[arg(long, value_name = "FILE.png")]
    pub plot: Option<PathBuf>,
}

/// `eeac tune-pid` flags.
#[derive(Debug, Args)]
pub struct TuneArgs {
    /// Configuration (airframe, task timing; the suite is always `step`).
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Gain preset to start from.
    #[arg(long, default_value = "gymfc")]
    pub start: String,
    /// Episodes per objective evaluation.
    #[arg(long, default_value_t = 16, value_parser = clap::value_parser!(u32).range(1..=10_000))]
    pub episodes: u32,
    /// Seed of the evaluation episodes.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Rounds of the coordinate search over all nine gains.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..=50))]
    pub rounds: u32,
}

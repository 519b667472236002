//! `eeac follow`: evaluate every checkpoint of a training run while it
//! trains, as `eeac report` does, into a directory of its own, until the
//! run has finished ([`crate::follow`] does the work).

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;
use eeac_common::task::Suite;

use crate::options::{ClientTlsArgs, ConfigArgs, SuiteArg, Switch};

/// `eeac follow` flags.
#[derive(Debug, Args)]
pub struct FollowArgs {
    /// Evaluation configuration (default: the run's, from its first
    /// checkpoint).
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Learner URL to follow.
    #[arg(long, value_name = "URL")]
    pub learner: String,
    /// Directory of the evaluation (`checkpoints.csv`, figures, the
    /// downloaded checkpoints); an existing one is resumed.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Target suite (default `ep`).
    #[arg(long, value_enum)]
    pub suite: Option<SuiteArg>,
    /// Episodes per checkpoint.
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u32).range(1..=100_000))]
    pub episodes: u32,
    /// Evaluation seed: the same seed gives every checkpoint the same
    /// targets and noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Actuator (OU) noise on or off (overrides `actuator_noise.enabled`).
    #[arg(long, value_enum)]
    pub actuator_noise: Option<Switch>,
    /// Figures, token and TLS.
    #[command(flatten)]
    pub link: FollowLinkArgs,
}

/// The flags `eeac follow` and `eeac eval --follow` share beyond the
/// evaluation's own: how often to redraw, and how to reach the learner.
#[derive(Debug, Args)]
pub struct FollowLinkArgs {
    /// Redraw the figures after every N evaluated checkpoints (and at the
    /// end).
    #[arg(long, value_name = "N", default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
    pub plot_every: u64,
    /// Token for the learner (`authorization: Bearer <token>`).
    #[arg(long, env = "EEAC_AUTH_TOKEN", hide_env_values = true)]
    pub auth_token: Option<String>,
    /// TLS to the followed learner.
    #[command(flatten)]
    pub tls: ClientTlsArgs,
}

/// Runs `eeac follow`.
pub fn exec(args: FollowArgs) -> Result<()> {
    crate::follow::run(crate::follow::Options {
        learner: args.learner,
        out: args.out,
        config: args.config.config,
        suite: args.suite.map_or(Suite::Ep, SuiteArg::suite),
        episodes: args.episodes,
        seed: args.seed,
        actuator_noise: args.actuator_noise.map(Switch::is_on),
        plot_every: args.link.plot_every,
        auth_token: args.link.auth_token,
        tls: args.link.tls.files(),
    })
}

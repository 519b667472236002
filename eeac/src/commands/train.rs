//! `eeac train`: a whole training run on one box. This command only
//! dispatches: with `--transport shm` (the default) or `grpc` to the process
//! launcher ([`crate::launch`]), with `inproc` to the in-process loop
//! ([`crate::inproc`]). All three train bit-identically in sync mode.
//!
//! Run directory (`--out`, default `runs/<preset>-s<seed>`):
//!
//! | path | what |
//! |---|---|
//! | `config.toml` | the full configuration of the run |
//! | `progress.csv` | one row per update, CleanRL metric names |
//! | `checkpoints/step-XXXXXXXXX.safetensors` | every `run.checkpoint_every_steps`, and at the end |
//!
//! Checkpoints are written at the first update boundary at or after each
//! multiple of `run.checkpoint_every_steps` and named by the step actually
//! reached (the defaults, 2 actors × 10 envs × 500 steps = 10 000 steps per
//! update, land exactly on the multiples). Ctrl-C (or SIGTERM) finishes the
//! update in progress, writes a final checkpoint and exits 0; a second
//! Ctrl-C exits at once.

use std::path::PathBuf;

use anyhow::{Result, bail};
use clap::{Args, ValueEnum};
use eeac_actor::remote::Plane;

use crate::launch::{Evaluation, launch};
use crate::options::RunArgs;

/// How trajectories reach the learner.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Transport {
    /// A learner process and actor processes, over iceoryx2 shared memory.
    Shm,
    /// A learner process and actor processes, over gRPC on loopback.
    Grpc,
    /// Actor threads and the learner in this process, over channels.
    Inproc,
}

/// `eeac train` flags.
#[derive(Debug, Args)]
pub struct TrainArgs {
    /// The run.
    #[command(flatten)]
    pub run: RunArgs,
    /// Data plane between actors and learner: `shm` (a learner process and
    /// actor processes over shared memory), `grpc` (the same processes over
    /// loopback gRPC) or `inproc` (threads in this process). See
    /// docs/guide/distributed.md, "Transports: which to pick".
    #[arg(long, value_enum, default_value = "shm")]
    pub transport: Transport,
    /// Start an evaluator process beside the run (`eeac follow`,
    /// 20 `ep` episodes of seed 0 per checkpoint, as `eeac report`): its
    /// lines show with the run's, its rows and figures go to `--eval-out`.
    /// Needs `--transport shm` or `grpc`.
    #[arg(long)]
    pub eval_follow: bool,
    /// Directory of that evaluation (default `evals/<run directory name>`).
    #[arg(long, value_name = "DIR", requires = "eval_follow")]
    pub eval_out: Option<PathBuf>,
}

/// Runs `eeac train`.
pub fn exec(args: TrainArgs) -> Result<()> {
    let evaluation = match (args.eval_follow, args.eval_out) {
        (false, _) => Evaluation::Off,
        (true, None) => Evaluation::InEvals,
        (true, Some(dir)) => Evaluation::Into(dir),
    };
    match args.transport {
        Transport::Shm => launch(args.run, Plane::Shm, evaluation),
        Transport::Grpc => launch(args.run, Plane::Grpc, evaluation),
        Transport::Inproc if evaluation != Evaluation::Off => {
            bail!("--eval-follow needs a learner to follow: use --transport shm or grpc, not inproc")
        }
        Transport::Inproc => crate::inproc::train(&args.run),
    }
}

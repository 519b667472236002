//! The command line: one file per command, each with its flags and an
//! `exec` that hands them, checked and converted, to the code that does the
//! work. [`Command`] lists the commands in the order of the help, and
//! `main` dispatches on it. Flag groups several commands share live in
//! [`crate::options`].

pub mod actor;
pub mod bench;
pub mod checkpoints;
pub mod eval;
pub mod export;
pub mod follow;
pub mod health;
pub mod learner;
pub mod report;
pub mod status;
pub mod sweep;
pub mod train;
pub mod tune_pid;

use clap::{Parser, Subcommand};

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
        eeac eval --controller constant --duty 0.5\n  \
        eeac eval --controller runs/eeac-s1/checkpoints/step-010000000.safetensors --suite step --plot step.png\n  \
        eeac eval --controller latest --run runs/eeac-s1 --actuator-noise off")]
    Eval(eval::EvalArgs),
    /// Evaluate each checkpoint of a training run while it trains (also
    /// spelt `eeac eval --follow`).
    #[command(after_help = "Examples:\n  \
        eeac follow --learner http://127.0.0.1:50051 --out evals/eeac-s1 --episodes 20 --seed 0\n  \
        eeac follow --learner https://learner:50051 --tls-ca ca.pem --out evals/cluster --plot-every 5")]
    Follow(follow::FollowArgs),
    /// Train a controller with PPO.
    #[command(after_help = "Examples:\n  \
        eeac train                                        # the eeac preset, 10 M steps, runs/eeac-s1\n  \
        eeac train --preset gymfc-ppo --steps 2000000 --seed 3 --out runs/gymfc\n  \
        eeac train --config my.toml --out runs/mine\n  \
        eeac train --out runs/mine --resume               # continue from the newest valid checkpoint\n  \
        eeac train --transport grpc --actors 2            # actor processes over loopback gRPC instead of shm\n  \
        eeac train --transport inproc                     # one process: actor threads and the learner\n  \
        eeac train --eval-follow                          # and an evaluator process: evals/eeac-s1/fig7.png grows")]
    Train(train::TrainArgs),
    /// Serve a training run: the learner alone, for a cluster.
    #[command(after_help = "Examples:\n  \
        eeac learner --listen 0.0.0.0:50051 --out runs/cluster --actors 8\n  \
        eeac learner --listen 0.0.0.0:50051 --out runs/cluster --no-shm   # gRPC actors only\n  \
        eeac learner --listen 0.0.0.0:50051 --out runs/cluster --tls-cert learner.pem --tls-key learner-key.pem --tls-ca ca.pem\n  \
        eeac learner --listen 0.0.0.0:50051 --out runs/cluster --health-listen 0.0.0.0:50052 --metrics-listen 0.0.0.0:9464")]
    Learner(learner::LearnerArgs),
    /// One actor process: step environments for a learner.
    #[command(after_help = "Examples:\n  \
        eeac actor --learner http://learner:50051 --transport grpc --envs 16\n  \
        eeac actor --learner http://127.0.0.1:50051 --transport shm          # on the learner's host\n  \
        eeac actor --learner https://learner:50051 --tls-ca ca.pem --tls-cert actor.pem --tls-key actor-key.pem")]
    Actor(actor::ActorArgs),
    /// Ask a learner's gRPC health service whether it is serving (exit 0)
    /// or not (exit 1): a container health check.
    #[command(after_help = "Examples:\n  \
        eeac health --learner http://127.0.0.1:50052\n  \
        eeac health --learner https://learner:50051 --tls-ca ca.pem")]
    Health(health::HealthArgs),
    /// Query a learner's status.
    #[command(
        after_help = "Examples:\n  eeac status --learner http://127.0.0.1:50051\n  eeac status --json\n  eeac status --watch"
    )]
    Status(status::StatusArgs),
    /// List or download a learner's checkpoints, or verify checkpoint files.
    #[command(subcommand)]
    Checkpoints(checkpoints::CheckpointsCommand),
    /// Evaluate the checkpoints of runs and sweeps against the PID, draw the
    /// paper's figures and rank everything on every metric.
    #[command(after_help = "Examples:\n  \
        eeac report --run runs/eeac-s1 --run runs/gymfc-ppo-s1 --out reports/paper --actuator-noise on\n  \
        eeac report --run runs/eeac-s1 --run sweeps/alpha --out reports/cmp   # a sweep: one ranked entry per point")]
    Report(report::ReportArgs),
    /// Train every point of a hyperparameter grid with several seeds,
    /// evaluate each run beside the PID on every suite, and tabulate and plot
    /// the results.
    #[command(after_help = "Examples:\n  \
        eeac sweep --grid grid.toml --seeds 3 --out sweeps/alpha            # run (or resume) the whole sweep\n  \
        eeac sweep --grid grid.toml --seeds 3 --out sweeps/alpha --point 4  # one point, e.g. one cluster job\n  \
        eeac sweep --out sweeps/alpha --collect                             # rebuild summary.md and the figure")]
    Sweep(sweep::SweepArgs),
    /// Measure the throughput of the simulator, the networks, the learner
    /// and end-to-end training.
    #[command(after_help = "Examples:\n  eeac bench\n  eeac bench --rounds 9 --json\n  \
        eeac bench --only follow/ --rounds 5 --figure docs/watching/bench.png")]
    Bench(bench::BenchArgs),
    /// Export a trained policy to run outside eeac: an ONNX model or a C99
    /// header and source.
    #[command(after_help = "Examples:\n  \
        eeac export --controller latest --run runs/eeac-s1 --format onnx -o eeac.onnx\n  \
        eeac export --controller runs/eeac-s1/checkpoints/step-010000000.safetensors --format c -o fw/eeac_policy.c")]
    Export(export::ExportArgs),
    /// Retune the PID gains by coordinate search on the step suite.
    #[command(after_help = "Example:\n  eeac tune-pid --start gymfc --episodes 16 --seed 1")]
    TunePid(tune_pid::TuneArgs),
}
